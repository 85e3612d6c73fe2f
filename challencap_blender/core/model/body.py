"""Template bodies: rest mesh, capture-joint positions, skin weights on the 15 joints, and linear
blend skinning (LBS) for a capture-skeleton pose.

The default template is the open ``anny`` body (MakeHuman-based, Apache-2.0 code, CC0 assets).
anny's frame is Z-up with the subject facing -Y; templates here are in the body frame of
``skeleton.py`` (x left, y up, z forward), metres.

Capture joints from anny's bones (rest bone heads):
  shoulders = upperarm01.{L,R}, elbows = lowerarm01, wrists = wrist,
  hips = upperleg01, knees = lowerleg01, ankles = foot,
  pelvis = midpoint of the hips, neck = midpoint of the shoulders, spine = midpoint of pelvis and
  neck - the same definitions the 2D keypoints use (keypoints.py), so image and model agree.
Skin weights: every anny bone drives one capture joint (ANNY_BONE_TO_JOINT; bones not listed -
fingers, toes, eyes, neck02, ... - follow their nearest listed ancestor); a vertex's weight on a
capture joint is the sum of its anny weights on the bones that joint drives, so rows sum to 1.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from .skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, Skeleton, quat_to_rotmat

ANNY_TO_BODY = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # (x, y, z)_anny -> (x, z, -y)

ANNY_JOINT_BONES = {
    "l_shoulder": "upperarm01.L",
    "l_elbow": "lowerarm01.L",
    "l_wrist": "wrist.L",
    "r_shoulder": "upperarm01.R",
    "r_elbow": "lowerarm01.R",
    "r_wrist": "wrist.R",
    "l_hip": "upperleg01.L",
    "l_knee": "lowerleg01.L",
    "l_ankle": "foot.L",
    "r_hip": "upperleg01.R",
    "r_knee": "lowerleg01.R",
    "r_ankle": "foot.R",
}

ANNY_BONE_TO_JOINT = {
    "root": "pelvis",
    "pelvis.L": "pelvis",
    "pelvis.R": "pelvis",
    "spine05": "pelvis",
    "spine04": "pelvis",
    "spine03": "pelvis",
    "spine02": "spine",
    "spine01": "spine",
    "neck01": "neck",
    "clavicle.L": "neck",
    "clavicle.R": "neck",
    **{bone: joint for joint, bone in ANNY_JOINT_BONES.items()},
}

PHENOTYPES = ("gender", "age", "muscle", "weight", "height", "proportions")


@dataclass(eq=False)
class Template:
    """A rigged template. vertices (V, 3) and joints (15, 3) in the body frame, metres; faces
    (F, 3) vertex indices; weights (V, 15), rows summing to 1."""

    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    name: str = "template"
    phenotype: dict[str, float] = field(default_factory=dict)

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.joints = np.asarray(self.joints, dtype=np.float64)
        self.weights = np.asarray(self.weights, dtype=np.float64)
        V = len(self.vertices)
        if self.weights.shape != (V, NUM_JOINTS):
            raise ValueError(f"weights must be (V, 15) = ({V}, 15), got {self.weights.shape}")
        if not np.allclose(self.weights.sum(1), 1.0, atol=1e-6):
            raise ValueError("skin weights must sum to 1 on every vertex")

    @property
    def skeleton(self) -> Skeleton:
        return Skeleton(self.joints)

    @property
    def height(self) -> float:
        """Standing height (m): the vertical extent of the rest mesh."""
        return float(np.ptp(self.vertices[:, 1]))

    def skin(self, quats: np.ndarray, root_t: np.ndarray, chunk: int = 16) -> np.ndarray:
        """Linear blend skinning: quats (T, 15, 4) wxyz + root translation (T, 3) -> posed
        vertices (T, V, 3) in the same frame as the motion (camera frame for a capture)."""
        quats = np.asarray(quats, dtype=np.float64)
        root_t = np.asarray(root_t, dtype=np.float64)
        single = quats.ndim == 2
        if single:
            quats, root_t = quats[None], root_t[None]
        skeleton = self.skeleton
        out = np.empty((len(quats), len(self.vertices), 3))
        for s in range(0, len(quats), chunk):
            pos, glob = skeleton.forward(quat_to_rotmat(quats[s : s + chunk]), root_t[s : s + chunk])
            # per-joint affine map x -> G_j (x - rest_j) + p_j, blended by the weights
            trans = pos - np.einsum("tjab,jb->tja", glob, self.joints)
            blended_rot = np.einsum("vj,tjab->tvab", self.weights, glob)
            blended_t = np.einsum("vj,tja->tva", self.weights, trans)
            out[s : s + chunk] = np.einsum("tvab,vb->tva", blended_rot, self.vertices) + blended_t
        return out[0] if single else out

    def save(self, path: str | Path) -> None:
        np.savez_compressed(
            path,
            vertices=self.vertices,
            faces=self.faces,
            joints=self.joints,
            weights=self.weights,
            name=self.name,
            phenotype_keys=np.array(list(self.phenotype), dtype=str),
            phenotype_values=np.array(list(self.phenotype.values()), dtype=float),
        )

    @classmethod
    def load(cls, path: str | Path) -> Template:
        with np.load(path, allow_pickle=False) as d:
            return cls(
                d["vertices"],
                d["faces"],
                d["joints"],
                d["weights"],
                str(d["name"]),
                dict(zip(d["phenotype_keys"].tolist(), d["phenotype_values"].tolist(), strict=False)),
            )


def capture_joints_from_bones(bone_heads: dict[str, np.ndarray]) -> np.ndarray:
    """(15, 3) capture joints from named bone heads (body frame), by the module's definitions."""
    joints = np.zeros((NUM_JOINTS, 3))
    for joint, bone in ANNY_JOINT_BONES.items():
        joints[JOINT_INDEX[joint]] = bone_heads[bone]
    joints[JOINT_INDEX["pelvis"]] = 0.5 * (joints[JOINT_INDEX["l_hip"]] + joints[JOINT_INDEX["r_hip"]])
    joints[JOINT_INDEX["neck"]] = 0.5 * (joints[JOINT_INDEX["l_shoulder"]] + joints[JOINT_INDEX["r_shoulder"]])
    joints[JOINT_INDEX["spine"]] = 0.5 * (joints[JOINT_INDEX["pelvis"]] + joints[JOINT_INDEX["neck"]])
    return joints


def bone_to_joint_map(bone_labels: list[str], bone_parents: list[int]) -> np.ndarray:
    """(B,) capture-joint index driving each anny bone (unlisted bones follow their ancestors)."""
    out = np.full(len(bone_labels), -1)
    for b in range(len(bone_labels)):
        a = b
        while bone_labels[a] not in ANNY_BONE_TO_JOINT:
            a = bone_parents[a]
            if a < 0:
                raise ValueError(f"anny bone {bone_labels[b]!r} has no ancestor in ANNY_BONE_TO_JOINT")
        out[b] = JOINT_INDEX[ANNY_BONE_TO_JOINT[bone_labels[a]]]
    return out


def _check_phenotype(values: dict[str, float]) -> dict[str, float]:
    out = {}
    for k, v in values.items():
        if k not in PHENOTYPES:
            raise ValueError(f"unknown phenotype {k!r}; anny's are {', '.join(PHENOTYPES)}")
        if not 0.0 <= float(v) <= 1.0:
            raise ValueError(f"phenotype {k}={v} is outside anny's slider range [0, 1]")
        out[k] = float(v)
    return out


@lru_cache(maxsize=2)
def _anny_model(local_changes: bool = False):
    os.environ.setdefault("ANNY_CACHE_DIR", str(Path.home() / ".cache" / "challencap" / "anny"))
    try:  # anny skins with NVIDIA warp, which announces itself (and the missing GPU) on stdout
        import warp

        warp.config.quiet = True
    except ImportError:
        pass
    import anny  # heavy (torch, warp); the first construction builds anny's cache (minutes)

    return anny.Anny(local_changes="default" if local_changes else "none")


def anny_model(local_changes: bool = False):
    """The shared anny model (built once per process; its first build fills anny's cache);
    ``local_changes`` adds anny's 254 per-region shape parameters (fitting scans uses them)."""
    return _anny_model(local_changes)


def anny_capture_weights(model) -> np.ndarray:
    """(V, 15) anny's skin weights summed onto the capture joints (rows sum to 1)."""
    labels = list(model.bone_labels)
    owner = bone_to_joint_map(labels, list(model.bone_parents))
    bone_idx = model.vertex_bone_indices.cpu().numpy()
    bone_w = model.vertex_bone_weights.cpu().numpy()
    weights = np.zeros((len(bone_idx), NUM_JOINTS))
    rows = np.repeat(np.arange(len(bone_idx)), bone_idx.shape[1])
    np.add.at(weights, (rows, owner[bone_idx.ravel()]), bone_w.ravel())
    return weights / weights.sum(1, keepdims=True)


def anny_template(
    gender: float = 0.5,
    age: float = 0.5,
    muscle: float = 0.5,
    weight: float = 0.5,
    height: float = 0.5,
    proportions: float = 0.5,
) -> Template:
    """The default template: anny's body for the given phenotype sliders (each in [0, 1]; 0.5 is
    anny's average adult; ``height`` 0 -> short, 1 -> tall). Rest pose is anny's A-pose."""
    import torch

    phenotype = _check_phenotype(
        dict(gender=gender, age=age, muscle=muscle, weight=weight, height=height, proportions=proportions)
    )
    model = _anny_model()
    with torch.no_grad():
        out = model(phenotype_kwargs={k: torch.tensor([v], dtype=model.dtype) for k, v in phenotype.items()})
    vertices = out["rest_vertices"][0].cpu().numpy() @ ANNY_TO_BODY.T
    heads = out["rest_bone_heads"][0].cpu().numpy() @ ANNY_TO_BODY.T
    labels = list(model.bone_labels)
    joints = capture_joints_from_bones({name: heads[i] for i, name in enumerate(labels)})

    weights = anny_capture_weights(model)
    faces = model.get_triangular_faces().cpu().numpy()
    return Template(vertices, faces, joints, weights, name="anny", phenotype=phenotype)


__all__ = ["Template", "anny_template", "capture_joints_from_bones", "JOINT_NAMES"]
