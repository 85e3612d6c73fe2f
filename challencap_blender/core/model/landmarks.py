"""BlazePose's 33 landmarks: their names, left/right twins and foot points, and where they sit on
the template's surface: a sparse, non-negative vertex regressor
(like SMPL's joint regressors) that says where, on the posed anny mesh, the detector puts each
of its landmarks - its own definitions of hip, shoulder, ankle and wrist, which are not anny's
joint centres.

``weights/landmark_regressor.json`` holds, per landmark in BlazePose's order
(keypoints.MEDIAPIPE_LANDMARK_NAMES), a few anny vertex indices and their weights (≥ 0, summing
to 1). scripts/models/fit_landmark_regressor.py fits it on rendered training takes, where the posed
mesh is known and mediapipe saw the render. It applies to templates with anny's topology (the
default body at any phenotype); for other templates (rigs, scans) ``regressor_for`` is None and
capture keeps the joint centres.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..util.paths import WEIGHTS
from .skeleton import quat_to_rotmat

#: the capture joints' mediapipe landmark indices
MEDIAPIPE_LANDMARKS = {
    "l_shoulder": 11,
    "r_shoulder": 12,
    "l_elbow": 13,
    "r_elbow": 14,
    "l_wrist": 15,
    "r_wrist": 16,
    "l_hip": 23,
    "r_hip": 24,
    "l_knee": 25,
    "r_knee": 26,
    "l_ankle": 27,
    "r_ankle": 28,
}


#: mediapipe pose's 33 landmarks, in its order (motion.npz's ``landmarks2d`` / ``landmarks3d_cam``)
MEDIAPIPE_LANDMARK_NAMES: tuple[str, ...] = (
    "nose", "l_eye_inner", "l_eye", "l_eye_outer", "r_eye_inner", "r_eye", "r_eye_outer", "l_ear", "r_ear",
    "mouth_left", "mouth_right", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist",
    "l_pinky", "r_pinky", "l_index", "r_index", "l_thumb", "r_thumb", "l_hip", "r_hip", "l_knee", "r_knee",
    "l_ankle", "r_ankle", "l_heel", "r_heel", "l_foot_index", "r_foot_index",
)  # fmt: skip


NUM_LANDMARKS = len(MEDIAPIPE_LANDMARK_NAMES)


_LANDMARK_INDEX = {n: i for i, n in enumerate(MEDIAPIPE_LANDMARK_NAMES)}


def _twin(name: str) -> str:
    for a, b in (("l_", "r_"), ("r_", "l_"), ("_left", "_right"), ("_right", "_left")):
        if name.startswith(a) or name.endswith(a):
            return name.replace(a, b, 1) if name.startswith(a) else name[: -len(a)] + b
    return name


#: the landmark permutation of a left/right label swap
LANDMARK_SWAP = np.array([_LANDMARK_INDEX[_twin(n)] for n in MEDIAPIPE_LANDMARK_NAMES])
#: the legs' landmarks (hips, knees, ankles, heels, toes); the face, arms and hands are the upper body
LANDMARK_LEGS = np.array(
    [any(w in n for w in ("hip", "knee", "ankle", "heel", "foot_index")) for n in MEDIAPIPE_LANDMARK_NAMES]
)
#: the permutations swapping only the upper body's, or only the legs', landmarks (skeleton.swap_halves)
LANDMARK_UPPER_SWAP = np.where(LANDMARK_LEGS, np.arange(len(LANDMARK_SWAP)), LANDMARK_SWAP)
LANDMARK_LEGS_SWAP = np.where(LANDMARK_LEGS, LANDMARK_SWAP, np.arange(len(LANDMARK_SWAP)))


#: the foot points of contacts (T, 4): heel and toe (foot index), left then right
FOOT_LANDMARKS = np.array([_LANDMARK_INDEX[n] for n in ("l_heel", "l_foot_index", "r_heel", "r_foot_index")])


LANDMARK_REGRESSOR = WEIGHTS / "landmark_regressor.json"


@dataclass
class LandmarkRegressor:
    """Sparse vertex weights: ``vertices`` (33, K) int and ``weights`` (33, K) float (zero-padded,
    rows sum to 1) over a mesh of ``vertex_count`` vertices."""

    vertices: np.ndarray
    weights: np.ndarray
    vertex_count: int

    def to_dict(self) -> dict:
        return {
            "vertex_count": self.vertex_count,
            "landmarks": {
                name: {
                    "vertices": [int(v) for v, w in zip(vs, ws, strict=False) if w > 0],
                    "weights": [round(float(w), 6) for w in ws if w > 0],
                }
                for name, vs, ws in zip(MEDIAPIPE_LANDMARK_NAMES, self.vertices, self.weights, strict=False)
            },
        }

    @classmethod
    def from_dict(cls, d: dict) -> LandmarkRegressor:
        rows = [d["landmarks"][name] for name in MEDIAPIPE_LANDMARK_NAMES]
        K = max(len(r["vertices"]) for r in rows)
        verts = np.zeros((NUM_LANDMARKS, K), np.int64)
        weights = np.zeros((NUM_LANDMARKS, K))
        for i, r in enumerate(rows):
            n = len(r["vertices"])
            verts[i, :n], weights[i, :n] = r["vertices"], r["weights"]
        weights /= weights.sum(1, keepdims=True)
        return cls(verts, weights, int(d["vertex_count"]))

    def apply(self, vertices: np.ndarray) -> np.ndarray:
        """Landmarks (..., 33, 3) of posed vertices (..., V, 3)."""
        return np.einsum("...lkc,lk->...lc", vertices[..., self.vertices, :], self.weights)


def load_landmark_regressor(path: str | Path = LANDMARK_REGRESSOR) -> LandmarkRegressor:
    """The shipped regressor (scripts/models/fit_landmark_regressor.py writes it)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no landmark regressor; run scripts/models/fit_landmark_regressor.py")
    return LandmarkRegressor.from_dict(json.loads(path.read_text()))


def regressor_for(template) -> LandmarkRegressor | None:
    """The shipped regressor if ``template`` has its mesh's topology (anny's), else None."""
    try:
        reg = load_landmark_regressor()
    except FileNotFoundError:
        return None
    return reg if len(template.vertices) == reg.vertex_count else None


def posed_landmarks(template, quats: np.ndarray, root_t: np.ndarray, regressor: LandmarkRegressor) -> np.ndarray:
    """(T, 33, 3) BlazePose's landmarks on the template posed by quats (T, 15, 4) wxyz and
    root_t (T, 3) m, in the motion's frame: LBS of the regressor's vertices only."""
    from ..util.frames import in_frame_chunks

    used = np.unique(regressor.vertices)
    index = np.searchsorted(used, regressor.vertices)

    def landmarks(q, t):
        return np.einsum("tlkc,lk->tlc", posed_vertices(template, q, t, used)[:, index], regressor.weights)

    return in_frame_chunks(landmarks, np.asarray(quats, float), np.asarray(root_t, float))


def posed_vertices(template, quats: np.ndarray, root_t: np.ndarray, used: np.ndarray) -> np.ndarray:
    """(T, n, 3) the template's vertices ``used`` (n,) posed by quats (T, 15, 4) wxyz and root_t
    (T, 3) m (linear blend skinning of those vertices only)."""
    skeleton = template.skeleton
    pos, glob = skeleton.forward(quat_to_rotmat(np.asarray(quats, float)), np.asarray(root_t, float))
    trans = pos - np.einsum("tjab,jb->tja", glob, template.joints)
    w = template.weights[used]  # (n, 15)
    rot = np.einsum("vj,tjab->tvab", w, glob)
    return np.einsum("tvab,vb->tva", rot, template.vertices[used]) + np.einsum("vj,tja->tva", w, trans)


def posed_keypoints(template, quats: np.ndarray, root_t: np.ndarray, model: str = "landmarks") -> np.ndarray:
    """(T, 15, 3) the capture keypoints on the posed template (quats (T, 15, 4) wxyz, root_t
    (T, 3) m): the detector's definitions (keypoint_regressor) for ``model`` 'landmarks' and an
    anny-topology template, else the joint centres."""
    found = keypoint_regressor(template) if model == "landmarks" else None
    if found is None:
        return template.skeleton.joints_from_quats(quats, root_t)
    used, W = found
    return np.einsum("jv,tvc->tjc", W, posed_vertices(template, quats, root_t, used))


def keypoint_regressor(template) -> tuple[np.ndarray, np.ndarray] | None:
    """The 15 capture keypoints as the detector defines them, on ``template``'s surface: the
    vertices used (n,) and each keypoint's weights over them (15, n) - the regressor's landmark
    for the 12 mapped joints, and as keypoints.complete_torso derives them, the pelvis and neck
    as midpoints of the hips and shoulders and the spine as the midpoint of those. None where
    the template does not have the regressor's topology."""
    from .landmarks import MEDIAPIPE_LANDMARKS
    from .skeleton import JOINT_INDEX, NUM_JOINTS

    reg = regressor_for(template)
    if reg is None:
        return None
    used = np.unique(reg.vertices[reg.weights > 0])
    dense = np.zeros((NUM_LANDMARKS, len(used)))
    for lm in range(NUM_LANDMARKS):
        keep = reg.weights[lm] > 0
        np.add.at(dense[lm], np.searchsorted(used, reg.vertices[lm, keep]), reg.weights[lm, keep])
    W = np.zeros((NUM_JOINTS, len(used)))
    for joint, lm in MEDIAPIPE_LANDMARKS.items():
        W[JOINT_INDEX[joint]] = dense[lm]
    J = JOINT_INDEX
    W[J["pelvis"]] = 0.5 * (W[J["l_hip"]] + W[J["r_hip"]])
    W[J["neck"]] = 0.5 * (W[J["l_shoulder"]] + W[J["r_shoulder"]])
    W[J["spine"]] = 0.5 * (W[J["pelvis"]] + W[J["neck"]])
    needed = W.any(0)  # the face, hands and feet landmarks' vertices are not keypoints
    return used[needed], W[:, needed]


#: the keypoints whose offsets the initial fit uses: the limbs'. With the torso's too (hips,
#: shoulders and the points between them) the fit got worse on the 34 tuning takes (12 of them:
#: MPJPE 210.4 -> 230.1 mm, absolute 644 -> 857 mm); with the limbs' only it got better (206.8,
#: 613): the torso placement of the cold starts is tuned to the joint centres.
FIT_OFFSET_JOINTS = ("l_elbow", "l_wrist", "r_elbow", "r_wrist", "l_knee", "l_ankle", "r_knee", "r_ankle")


def keypoint_offsets(template, joints: tuple[str, ...] | None = FIT_OFFSET_JOINTS) -> np.ndarray | None:
    """(15, 3) where the detector's keypoints sit relative to the template's joints at rest
    (body frame, metres): keypoint_regressor's points minus the joints, for ``joints`` (None:
    all; the others 0); the initial fit carries them rigidly with each joint's parent bone
    (kinematics.offset_points). None where the template does not have the regressor's topology."""
    from .skeleton import JOINT_INDEX

    found = keypoint_regressor(template)
    if found is None:
        return None
    used, W = found
    offsets = W @ template.vertices[used] - template.joints
    if joints is not None:
        keep = np.zeros(len(offsets), bool)
        keep[[JOINT_INDEX[n] for n in joints]] = True
        offsets[~keep] = 0.0
    return offsets
