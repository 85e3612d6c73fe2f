"""The capture's world: gravity (gravity.py), the support levels (support.py) and the flight
phases (flight.py) under a motion, estimated in that order, and what the robust optimization's
E_C and E_G take from them (``WorldTerms``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..detect.contacts import HEELS
from ..model.mass import centre_of_mass
from ..util.frames import in_frame_chunks
from ..util.schema import OptionGroup, option
from .flight import (
    FLIGHT_MIN_FRAMES,
    falls_freely,
    feet_leave_ground,
    flight_phases,
    flight_scale,
    hand_contacts,
)
from .gravity import (
    CAMERA_UP,
    LEVEL_HINT_SIGMA_DEG,
    Cue,
    G,
    Gravity,
    angle,
    balance_cue,
    flight_cue,
    parse_up,
    pick_image_cue,
    vote,
)
from .ground import foot_offsets, foot_positions
from .support import LEVEL_MIN_FRAMES, LEVEL_TOLERANCE, SupportLevels, contact_cue, find_levels

G_HALF = 0.5 * G


@dataclass
class WorldOptions(OptionGroup):
    """How capture finds gravity, the support levels and flight (core/optimize/world.py)."""

    up: str = option(
        "auto",
        help="which way is up: auto (a vote of the body standing upright, the foot contacts, the scene's vertical "
        "lines and flight), level (also trust that the camera is level), or X,Y,Z (the up direction in the camera "
        "frame, x right, y down, z forward; taken as given)",
        metavar="UP",
    )
    image_lines: bool = option(
        True, help="let the scene's straight vertical lines vote on up (a still camera's background)", advanced=True
    )
    support_levels: int = option(
        4, help="the most support levels (floor, box, steps) the feet may stand on (1: one flat floor)", min=1, max=16
    )
    level_tolerance: float = option(
        LEVEL_TOLERANCE, help="metres: contact points this close in height stand on one level", min=0.005, max=1.0,
        advanced=True,
    )  # fmt: skip
    level_min_frames: int = option(
        LEVEL_MIN_FRAMES, help="the fewest frames of contact that make a support level", min=1, advanced=True
    )
    flight_min_frames: int = option(
        FLIGHT_MIN_FRAMES, help="frames: the shortest run with no foot or hand in contact that is a flight phase",
        min=2, advanced=True,
    )  # fmt: skip

    def __post_init__(self):
        super().__post_init__()
        parse_up(self.up)  # a clear error now


@dataclass
class World:
    """What ``estimate_world`` found: gravity, the support levels (None where no foot stands
    anywhere long enough), the flight phases ([first, last) frames) and each phase's scale
    estimate (P, 2) [s, its standard deviation] (flight.flight_scale); ``warnings`` for the user."""

    gravity: Gravity
    levels: SupportLevels | None
    phases: list[tuple[int, int]]
    scales: np.ndarray
    warnings: list[str] = field(default_factory=list)

    @property
    def ground_plane(self) -> np.ndarray:
        """(4,) [n, d] the lowest level's plane (Blender's Z = 0), or None without levels."""
        return None if self.levels is None else self.levels.plane(0)

    def arrays(self) -> dict[str, np.ndarray]:
        """motion.npz's world arrays: gravity (3,) (unit, camera frame, down), gravity_cues (JSON,
        with the world's warnings),
        gravity_residuals (K,) degrees, flight_phases (P, 2), flight_scale (P, 2) and the levels'
        (support.SupportLevels.arrays)."""
        out = {
            "gravity": self.gravity.vector,
            "gravity_cues": np.array(self.gravity.to_json(self.warnings)),
            "gravity_residuals": np.degrees(self.gravity.residuals),
            "flight_phases": np.array(self.phases, dtype=int).reshape(-1, 2),
            "flight_scale": np.asarray(self.scales, float).reshape(-1, 2),
        }
        if self.levels is not None:
            out |= self.levels.arrays()
        return out


def motion_points(template, quats: np.ndarray, root_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(joints (T, 15, 3), foot points (T, 4, 3)) of a motion on ``template`` (camera frame, m)."""
    from ..model.skeleton import quat_to_rotmat

    offsets = foot_offsets(template)

    def one(q, t):
        pos, glob = template.skeleton.forward(quat_to_rotmat(q), t)
        return np.concatenate([pos, foot_positions(pos, glob, offsets)], axis=1)

    both = in_frame_chunks(one, np.asarray(quats, float), np.asarray(root_t, float))
    return both[:, :15], both[:, 15:]


def estimate_world(
    template,
    quats: np.ndarray,
    root_t: np.ndarray,
    contacts: np.ndarray,
    fps: float,
    options: WorldOptions | None = None,
    image_cues: list[Cue] | None = None,
    gravity: Gravity | None = None,
) -> World:
    """Gravity, the support levels and the flight phases under a motion (quats (T, 15, 4) wxyz,
    root_t (T, 3) m, camera frame) on ``template``, from its foot contacts (T, 4) at ``fps``.
    ``image_cues``: the scene's candidate verticals (gravity.image_lines_cue), where found;
    ``gravity``: a vote already made (the levels are found again under a later motion)."""
    o = options or WorldOptions()
    joints, points = motion_points(template, quats, root_t)
    contacts = np.nan_to_num(np.asarray(contacts, float))
    com = centre_of_mass(joints)
    if gravity is None:
        body = balance_cue(com, points, contacts, fps)
        image = pick_image_cue(image_cues or [], body) if o.image_lines else None
        prior = body.up if body is not None else (image.up if image is not None else CAMERA_UP)
        candidates = flight_phases(contacts, None, o.flight_min_frames)
        cues: list[Cue | None] = [body, image]
        cues.append(contact_cue(points, contacts, prior, candidates, o.level_min_frames))
        cues.append(flight_cue(com, [p for p in candidates if _falls_somewhere(com, p, fps)], fps))
        if o.up.strip().lower() == "level":
            cues.append(Cue("level camera", CAMERA_UP.copy(), np.radians(LEVEL_HINT_SIGMA_DEG), 1))
        gravity = vote(cues, parse_up(o.up))
    up = gravity.up
    levels = find_levels(points, contacts, up, o.level_tolerance, o.level_min_frames, o.support_levels)
    phases = flight_phases(contacts, hand_contacts(joints, levels, up), o.flight_min_frames)
    phases = [p for p in phases if falls_freely(com, p, fps, up) and feet_leave_ground(points, levels, p)]
    scales = np.array([flight_scale(com, p, fps, up) for p in phases]).reshape(-1, 2)
    warnings = list(gravity.warnings) + camera_motion_warning(com, points, contacts, fps)
    for (a, b), (s, sd) in zip(phases, scales, strict=True):
        if np.isfinite(s) and sd < 0.1 and abs(s - 1.0) > max(3 * sd, 0.15):
            warnings.append(
                f"the flight at frames {a}-{b - 1} falls as if the scene were {s:.2f}x the size the body's "
                f"proportions say (± {sd:.2f}): check the focal length (--fov / --intrinsics) or the body's height"
            )
    return World(gravity, levels, phases, scales, warnings)


#: degrees: the body's vertical in the clip's first and second halves further apart than this says the camera moved
CAMERA_MOTION_DEG = 25.0  # still cameras gave up to 21° (a synthetic cartwheel) and 16° (the demo's cam01)


def camera_motion_warning(com: np.ndarray, points: np.ndarray, contacts: np.ndarray, fps: float) -> list[str]:
    """A warning where the balance cue of the clip's first half and of its second half disagree
    by more than CAMERA_MOTION_DEG: the camera turned (a handheld pan or tilt), and one up
    direction cannot hold for the whole clip."""
    half = len(com) // 2
    first = balance_cue(com[:half], points[:half], contacts[:half], fps)
    second = balance_cue(com[half:], points[half:], contacts[half:], fps)
    if first is None or second is None:
        return []
    gap = float(np.degrees(angle(first.up, second.up)))
    if gap <= CAMERA_MOTION_DEG:
        return []
    return [
        f"the body's vertical turns by {gap:.0f}° between the clip's halves: the camera seems to move (a pan or "
        "tilt); capture assumes a still camera, so up is the clip's average and the world may lean in parts"
    ]


def world_warnings(extras: dict) -> list[str]:
    """The world's warnings saved in a capture's extras (motion.npz's gravity_cues)."""
    import json

    if "gravity_cues" not in extras:  # a capture without feet on the ground, or from before
        return []
    return list(json.loads(str(extras["gravity_cues"])).get("warnings", []))


def _falls_somewhere(com: np.ndarray, phase: tuple[int, int], fps: float) -> bool:
    """Whether the CoM accelerates at G/2-2G in some direction over ``phase`` (a flight cue
    before gravity is known)."""
    from .gravity import fit_acceleration

    acc, cov = fit_acceleration(com[phase[0] : phase[1]], fps)
    return acc is not None and G_HALF < np.linalg.norm(acc) < 4 * G_HALF and np.sqrt(np.trace(cov)) < G_HALF


@dataclass
class WorldTerms:
    """What E_C and E_G take from the world, per frame: ``up`` (3,); ``heel_d`` (T, 2) the plane
    offset d of the level under each heel (n·X + d = height over it); ``phase`` (T,) int: the
    flight phase each frame is in (-1: none); ``fps``."""

    up: np.ndarray
    heel_d: np.ndarray
    phase: np.ndarray
    fps: float

    def frames(self, rows: slice) -> WorldTerms:
        """These terms over the frames ``rows``."""
        return WorldTerms(self.up, self.heel_d[rows], self.phase[rows], self.fps)

    @property
    def ground(self) -> np.ndarray:
        """(4,) one plane for E_C's checks: up through the median level offset."""
        return np.concatenate([self.up, [float(np.median(self.heel_d))]])

    def phases(self) -> list[tuple[int, int]]:
        """The flight phases as [first, last) frame ranges of these frames."""
        out = []
        for k in np.unique(self.phase[self.phase >= 0]):
            idx = np.flatnonzero(self.phase == k)
            out.append((int(idx[0]), int(idx[-1]) + 1))
        return out


def world_terms(world: World, template, quats: np.ndarray, root_t: np.ndarray, fps: float) -> WorldTerms:
    """The optimization's WorldTerms from ``world`` under the motion so far (quats (T, 15, 4),
    root_t (T, 3))."""
    T = len(quats)
    up = world.gravity.up
    if world.levels is not None:
        _, points = motion_points(template, quats, root_t)
        heights = world.levels.offsets(points)[:, HEELS]
    else:
        heights = np.zeros((T, 2))
    phase = np.full(T, -1)
    for k, (a, b) in enumerate(world.phases):
        phase[a:b] = k
    return WorldTerms(up, -heights, phase, float(fps))
