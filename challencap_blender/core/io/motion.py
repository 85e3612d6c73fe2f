"""Motion: a captured skeletal motion and its ``motion.npz`` file format (a contract).

Keys every ``motion.npz`` has (later stages add keys, never rename these):
  joints3d_cam (T, 15, 3) m, camera frame (OpenCV: x right, y down, z forward)
  quats (T, 15, 4) wxyz: [:, 0] the root's rotation body -> camera, others local (skeleton.py)
  root_t (T, 3) m, the pelvis in the camera frame
  conf (T, 15) the confidence map C in [0, 1]
  joint_names (15,), fps (), K (3, 3) px
  keypoints2d (T, 15, 2) px and keypoints_conf (T, 15): the 2D detections the fit used
Also written: rest_joints (15, 3) body frame, frame_indices (T,), image_size (2,) = (width,
height) px, dist (k,) OpenCV distortion, theta (T, 30) joint angles, root_rotvec (T, 3).
A BlazePose capture also writes the detector's own 33 landmarks in its order
(keypoints.MEDIAPIPE_LANDMARK_NAMES; label flips undone): landmarks2d (T, 33, 2) px,
landmarks_visibility (T, 33), landmarks_world (T, 33, 3) m (hip-centred, NaN where nobody);
with the anny body, landmarks3d_cam (T, 33, 3) m: those landmarks on the captured body, in
the detector's own definitions (core/model/landmarks.py), camera frame;
and the feet (core/detect/contacts.py): contacts (T, 4) P(contact) of left heel, left toe, right heel,
right toe, and ground_plane (4,) [n, d] in the camera frame (n·X + d = height over it, m).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..model.skeleton import JOINT_NAMES, NUM_JOINTS, Skeleton, hemisphere_continuous
from ..util.files import atomic_write

REQUIRED_KEYS = ("joints3d_cam", "quats", "root_t", "conf", "joint_names", "fps", "K", "keypoints2d", "keypoints_conf")


@dataclass(eq=False)
class Motion:
    """A skeletal motion of T frames on a template skeleton (see module docstring for shapes)."""

    quats: np.ndarray
    root_t: np.ndarray
    conf: np.ndarray
    fps: float
    rest_joints: np.ndarray
    K: np.ndarray = field(default_factory=lambda: np.eye(3))
    keypoints2d: np.ndarray | None = None
    keypoints_conf: np.ndarray | None = None
    frame_indices: np.ndarray | None = None
    image_size: tuple[int, int] = (0, 0)
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        self.quats = hemisphere_continuous(np.asarray(self.quats, dtype=np.float64))
        self.root_t = np.asarray(self.root_t, dtype=np.float64)
        self.conf = np.asarray(self.conf, dtype=np.float64)
        T = len(self.quats)
        if self.quats.shape != (T, NUM_JOINTS, 4):
            raise ValueError(f"quats must be (T, 15, 4), got {self.quats.shape}")
        if self.root_t.shape != (T, 3) or self.conf.shape != (T, NUM_JOINTS):
            raise ValueError(
                f"root_t must be (T, 3) and conf (T, 15) for T={T}, got {self.root_t.shape} and {self.conf.shape}"
            )
        if not self.fps or self.fps <= 0:
            raise ValueError(f"fps must be positive, got {self.fps}")
        if self.keypoints2d is None:
            self.keypoints2d = np.zeros((T, NUM_JOINTS, 2))
            self.keypoints_conf = np.zeros((T, NUM_JOINTS))
        if self.frame_indices is None:
            self.frame_indices = np.arange(T)

    def __len__(self) -> int:
        return len(self.quats)

    @property
    def skeleton(self) -> Skeleton:
        return Skeleton(self.rest_joints)

    def joints3d(self) -> np.ndarray:
        """(T, 15, 3) joint positions in the camera frame, metres (forward kinematics)."""
        return self.skeleton.joints_from_quats(self.quats, self.root_t)

    def angles(self) -> tuple[np.ndarray, np.ndarray]:
        """(theta (T, 30), root rotation vector (T, 3)) via the map M."""
        return self.skeleton.quats_to_angles(self.quats)

    def save(self, path: str | Path) -> Path:
        """Write the motion to ``path`` (.npz), atomically (a crash never leaves half a file)."""
        path = Path(path)
        theta, root_rotvec = self.angles()
        arrays = dict(
            joints3d_cam=self.joints3d(),
            quats=self.quats,
            root_t=self.root_t,
            conf=self.conf,
            joint_names=np.array(JOINT_NAMES),
            fps=np.float64(self.fps),
            K=np.asarray(self.K, float),
            keypoints2d=np.asarray(self.keypoints2d, float),
            keypoints_conf=np.asarray(self.keypoints_conf, float),
            rest_joints=self.rest_joints,
            frame_indices=np.asarray(self.frame_indices),
            image_size=np.asarray(self.image_size, dtype=np.int64),
            dist=np.asarray(self.dist, float),
            theta=theta,
            root_rotvec=root_rotvec,
            **self.extras,
        )
        with atomic_write(path) as tmp:
            np.savez_compressed(tmp, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Motion:
        """Read a ``motion.npz``; raises ValueError naming any missing key, or saying the file is
        damaged (a truncated or corrupted archive)."""
        import zipfile
        import zlib

        try:
            return cls._load(path)
        except (zipfile.BadZipFile, zlib.error, EOFError, KeyError, TypeError, NotImplementedError) as exc:
            raise ValueError(f"{path}: not a ChallenCap motion file (damaged: {exc})") from None

    @classmethod
    def _load(cls, path: str | Path) -> Motion:
        try:
            archive = np.load(Path(path), allow_pickle=False)
        except FileNotFoundError:
            raise
        except (OSError, ValueError, EOFError) as exc:
            raise ValueError(f"{path}: not a ChallenCap motion file (not an .npz archive: {exc})") from None
        if not hasattr(archive, "files"):
            raise ValueError(f"{path}: not a ChallenCap motion file (a bare array, not an .npz archive)")
        with archive as data:
            missing = [k for k in REQUIRED_KEYS + ("rest_joints",) if k not in data]
            if missing:
                raise ValueError(f"{path}: not a ChallenCap motion file, missing {', '.join(missing)}")
            if tuple(data["joint_names"]) != JOINT_NAMES:
                raise ValueError(f"{path}: joint names {tuple(data['joint_names'])} are not the capture skeleton's")
            known = set(REQUIRED_KEYS) | {
                "rest_joints",
                "frame_indices",
                "image_size",
                "dist",
                "theta",
                "root_rotvec",
                "joints3d_cam",
            }
            extras = {k: data[k] for k in data.files if k not in known}
            return cls(
                quats=data["quats"],
                root_t=data["root_t"],
                conf=data["conf"],
                fps=float(data["fps"]),
                rest_joints=data["rest_joints"],
                K=data["K"],
                keypoints2d=data["keypoints2d"],
                keypoints_conf=data["keypoints_conf"],
                frame_indices=data.get("frame_indices", None),
                image_size=tuple(int(v) for v in data["image_size"]) if "image_size" in data else (0, 0),
                dist=data["dist"] if "dist" in data else np.zeros(0),
                extras=extras,
            )
