"""The initial fit's options (an option group of the capture's schema) and its result."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.skeleton import DOF_NAMES, NUM_DOF, Skeleton
from ..util.schema import OptionGroup, option


@dataclass
class FitOptions(OptionGroup):
    """Weights and solver settings of the initial fit (units: residuals are pixels / focal)."""

    min_confidence: float = option(
        0.3, help="keypoints below this confidence are ignored", min=0.0, max=1.0, advanced=True
    )
    min_joints: int = option(
        6, help="frames with fewer confident joints are interpolated", min=1, max=15, advanced=True
    )
    momentum_bridge: bool = option(
        True,
        help="bridge the root's rotation over unfitted frames with the body's angular velocity on both sides, "
        "whole turns included (a flip lost upside down still turns over), not the shortest rotation "
        "(core/fit/bridge.py)",
        advanced=True,
    )
    pose_prior: float = option(
        3e-3, help="sigma_pose: per-radian cost of leaving the rest pose", min=0.0, advanced=True
    )
    huber: float = option(
        0.03, help="robust loss threshold, in focal lengths (~50 px at f = 1700 px)", min=0.0, advanced=True
    )
    tolerance: float = option(
        1e-3, help="a problem stops when a step gains less than this fraction", min=0.0, advanced=True
    )
    start_iterations: int = option(
        6, help="LM iterations from each cold start, before keeping the best", min=0, advanced=True
    )
    iterations: int = option(20, help="further LM iterations from the best start", min=0, advanced=True)
    sweep_iterations: int = option(8, help="LM iterations of each neighbour warm start", min=0, advanced=True)
    sweeps: int = option(1, help="forward+backward neighbour warm-start sweeps", min=0, advanced=True)
    keyframe_step: int = option(
        4, help="cold-start every k-th frame; the others warm-start from neighbours", min=1, advanced=True
    )
    restart_error: float = option(
        0.02, help="... unless their RMS error exceeds this share of body height", min=0.0, advanced=True
    )
    yaw_starts: int = option(2, help="root orientations tried per frame on a cold start", min=1, advanced=True)
    max_batch: int = option(2048, help="problems solved at once (memory grows linearly with it)", min=1, advanced=True)
    window_frames: int = option(
        2048,
        help="longer takes are fitted in windows of this many frames, overlapping by a margin the neighbour "
        "sweeps cannot cross (bounds memory on hour-long takes; 0: the whole take at once)",
        min=0,
        advanced=True,
    )
    depth_flip: bool = option(True, help="also try each solution's torso mirrored in depth (monocular)", advanced=True)
    twin_path: bool = option(
        True,
        help="choose between each frame's fit and its body twin (mirrored in depth, limbs re-solved) over the "
        "whole take, by the smoothest plausible path, not frame by frame (monocular)",
        advanced=True,
    )
    twin_limbs: bool = option(
        False,
        help="on the twin path, also choose each arm's and leg's depth twins (its bend turned about the limb's "
        "line, the limb mirrored in depth, both) over the take (off: on the training takes it cost the initial "
        "fit 0.9 mm, docs/benchmarks.md)",
        advanced=True,
    )
    twin_velocity: float = option(
        0.01,
        help="cost per m² of joint motion (relative to the pelvis) between frames when choosing the twin path",
        min=0.0,
        advanced=True,
    )
    twin_acceleration: float = option(
        0.03,
        help="cost per m² of joint acceleration (per frame², relative to the pelvis) when choosing the twin path",
        min=0.0,
        advanced=True,
    )
    twin_jump: float = option(
        0.3,
        help="metres: on the twin path, joint motion or acceleration past this is charged as this much "
        "(a jump the fit makes anyway must not buy a wrong twin for many frames)",
        min=1e-6,
        advanced=True,
    )
    twin_world: float = option(
        0.01,
        help="weight of BlazePose's world landmarks (bone directions) when choosing the twin path",
        min=0.0,
        advanced=True,
    )
    world_choice: float = option(
        0.01,
        help="weight of BlazePose's world landmarks (bone directions) when choosing between a torso and its depth twin",
        min=0.0,
        advanced=True,
    )
    world_limbs: float = option(
        0.01,
        help="weight of BlazePose's world landmarks (bone directions) when choosing each limb's start on a cold start",
        min=0.0,
        advanced=True,
    )


@dataclass
class FitResult:
    """theta (T, 30) radians, root_rotvec (T, 3), root_t (T, 3) metres (camera frame for a
    monocular fit, world frame for multi-view), cost (T,) final energy, fitted (T,) False where
    the frame had too few keypoints and was interpolated, twins as below."""

    theta: np.ndarray
    root_rotvec: np.ndarray
    root_t: np.ndarray
    cost: np.ndarray
    fitted: np.ndarray
    #: (T, 5) bool: frames where the twin path took the body twin, then each limb's twin
    #: (core.model.depth_twins.LIMB_CHAINS), over the per-frame fit; None: not chosen
    twins: np.ndarray | None = None

    def quats(self, skeleton: Skeleton) -> np.ndarray:
        """The quaternion motion map Q_init (T, 15, 4) wxyz."""
        return skeleton.angles_to_quats(self.theta, self.root_rotvec)


#: Per-DoF multipliers of the pose prior: twists about a limb's own axis and the neck's
#: pitch (which moves no keypoint) are the least observable, so they cost more to use.
PRIOR_SCALE = np.ones(NUM_DOF)
for _name, _scale in (
    ("neck.x", 10.0),
    ("l_shoulder.y", 3.0),
    ("r_shoulder.y", 3.0),
    ("l_hip.y", 3.0),
    ("r_hip.y", 3.0),
    ("spine.y", 2.0),
    ("neck.y", 2.0),
    ("spine.x", 5.0),
    ("l_hip.x", 3.0),
    ("r_hip.x", 3.0),
    ("l_shoulder.x", 2.0),
    ("r_shoulder.x", 2.0),
):
    PRIOR_SCALE[DOF_NAMES.index(_name)] = _scale
