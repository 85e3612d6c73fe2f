"""The 15-joint capture skeleton of ChallenCap: joints, DoF, joint limits, FK and the map M.

Body frame (the template's rest frame): x = the subject's left, y = up, z = forward (the way the
subject faces), metres. A pose is ``S = (theta, R, t)``: 30 joint angles (radians), the root
rotation ``R`` (rotation vector, body frame -> camera/world frame) and the root translation ``t``
(metres). The quaternion form is ``Q`` (15, 4) wxyz: ``Q[0]`` is the root's global rotation,
``Q[j]`` (j > 0) joint j's rotation relative to its parent, expressed in the rest frame (axes of
the body frame, centred on the joint) - the SMPL convention. ``M`` maps between the two forms.

Every joint j > 0 has an orthonormal *DoF basis* ``B_j`` (3x3, columns are axes). Its rotation is
``R_j = B_j · Rx(a) · Ry(b) · Rz(c) · B_jᵀ`` with as many of (a, b, c) as it has DoF (3, 2 or 1;
missing ones are zero). Left-side bases come from the template's geometry; a right-side basis is
the mirror image of its left twin (``diag(1,-1,-1) · B``, built from the right limb's own
geometry), so ONE limits table serves both sides and a mirrored pose has identical angles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "spine",
    "neck",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "l_hip",
    "l_knee",
    "l_ankle",
    "r_hip",
    "r_knee",
    "r_ankle",
)
NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}
PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 3, 4, 2, 6, 7, 0, 9, 10, 0, 12, 13)

#: Body parts for HybridNet's hierarchical attention pooling (paper Fig. 3).
BODY_PARTS: dict[str, tuple[int, ...]] = {
    "torso": (0, 1, 2),
    "left_arm": (3, 4, 5),
    "right_arm": (6, 7, 8),
    "left_leg": (9, 10, 11),
    "right_leg": (12, 13, 14),
}

#: Joints whose rotation moves no other capture joint (only the hand / foot mesh): a 2D
#: skeleton fit cannot observe them, so fits leave them at zero.
LEAF_JOINTS = tuple(j for j in range(NUM_JOINTS) if j not in PARENTS)

# --- The joint-limit table (radians) ------------------------------------------------------------
# One row per DoF: (joint, axis label, lower, upper). Angles are relative to the template's rest
# pose (anny's A-pose: arms ~45 deg down, legs straight). Axis labels are the DoF basis columns:
#   spine, neck, shoulders, hips: x = left (+ bends the child forward for the spine/neck, swings
#     the arm / leg BACKWARD, so flexion is negative), y = up (twist), z = forward (+ raises the
#     left arm / leg sideways = abduction; mirrored on the right).
#   elbows, knees: the hinge axis; + is flexion (elbows bend the forearm forward, knees the shank
#     backward). For hinges the table's 0 is the STRAIGHT limb: a template whose rest pose has
#     bent elbows (anny's A-pose bends them ~43 deg) gets its rest bend subtracted
#     (Skeleton.lower / Skeleton.upper), so the limits mean the same anatomy for every template.
#   wrists: flex = about the elbow's hinge axis, dev = radial/ulnar deviation.
#   ankles: x = left (+ points the toes down = plantar flexion), z = forward (inversion).
# Ranges are generous (ChallenCap targets yoga, kicks, cartwheels) but physically plausible,
# after the usual clinical range-of-motion tables (AAOS), widened ~10-20 deg for athletes.
JOINT_LIMITS: tuple[tuple[str, str, float, float], ...] = (
    ("spine", "x", -0.60, 1.20),
    ("spine", "y", -0.70, 0.70),
    ("spine", "z", -0.60, 0.60),
    ("neck", "x", -0.60, 0.90),
    ("neck", "y", -0.60, 0.60),
    ("neck", "z", -0.40, 0.40),
    ("l_shoulder", "x", -3.10, 1.10),
    ("l_shoulder", "y", -1.50, 1.50),
    ("l_shoulder", "z", -0.90, 2.60),
    ("l_elbow", "hinge", -0.10, 2.70),
    ("l_wrist", "flex", -1.20, 1.20),
    ("l_wrist", "dev", -0.50, 0.60),
    ("r_shoulder", "x", -3.10, 1.10),
    ("r_shoulder", "y", -1.50, 1.50),
    ("r_shoulder", "z", -0.90, 2.60),
    ("r_elbow", "hinge", -0.10, 2.70),
    ("r_wrist", "flex", -1.20, 1.20),
    ("r_wrist", "dev", -0.50, 0.60),
    ("l_hip", "x", -2.50, 0.60),
    ("l_hip", "y", -0.80, 0.90),
    ("l_hip", "z", -0.60, 1.50),
    ("l_knee", "hinge", -0.10, 2.70),
    ("l_ankle", "x", -0.70, 0.90),
    ("l_ankle", "z", -0.50, 0.50),
    ("r_hip", "x", -2.50, 0.60),
    ("r_hip", "y", -0.80, 0.90),
    ("r_hip", "z", -0.60, 1.50),
    ("r_knee", "hinge", -0.10, 2.70),
    ("r_ankle", "x", -0.70, 0.90),
    ("r_ankle", "z", -0.50, 0.50),
)
NUM_DOF = len(JOINT_LIMITS)  # 30, as in the paper
DOF_JOINT = np.array([JOINT_INDEX[row[0]] for row in JOINT_LIMITS])
DOF_LOWER = np.array([row[2] for row in JOINT_LIMITS])
DOF_UPPER = np.array([row[3] for row in JOINT_LIMITS])
DOF_NAMES = tuple(f"{row[0]}.{row[1]}" for row in JOINT_LIMITS)
#: number of DoF per joint (0 for the root, whose rotation is R)
JOINT_NUM_DOF = np.bincount(DOF_JOINT, minlength=NUM_JOINTS)
#: index of each joint's first DoF in theta (-1 for the root)
JOINT_DOF_START = np.array([int(np.argmax(j == DOF_JOINT)) if j else -1 for j in range(NUM_JOINTS)])
#: the DoF a 2D joint fit can observe (all but the leaf joints')
OBSERVABLE_DOF = np.array([d for d in range(NUM_DOF) if DOF_JOINT[d] not in LEAF_JOINTS])

#: joint index permutation exchanging left and right (l_elbow <-> r_elbow, ...)
LEFT_RIGHT_SWAP = np.array(
    [
        JOINT_INDEX["r_" + n[2:]] if n.startswith("l_") else JOINT_INDEX["l_" + n[2:]] if n.startswith("r_") else i
        for i, n in enumerate(JOINT_NAMES)
    ]
)


def partial_swap(permutation: np.ndarray, moved: np.ndarray) -> np.ndarray:
    """The permutation (N,) that swaps only the indices ``moved`` (N,) bool with their twins
    under the left/right ``permutation`` (N,) and leaves the rest where they are."""
    out = np.arange(len(permutation))
    out[moved] = np.asarray(permutation)[moved]
    return out


#: the legs (hips, knees, ankles) and the upper body (the rest) of the 15 joints: a detector can
#: swap the labels of one half without the other (BlazePose tracking a crop swaps the arms a
#: frame before the legs), so the label-flip fix relabels each half on its own
LEG_JOINTS = np.array([n.endswith(("hip", "knee", "ankle")) for n in JOINT_NAMES])
UPPER_SWAP = partial_swap(LEFT_RIGHT_SWAP, ~LEG_JOINTS)
LEGS_SWAP = partial_swap(LEFT_RIGHT_SWAP, LEG_JOINTS)


def swap_halves(values: np.ndarray, flips: np.ndarray, upper: np.ndarray, legs: np.ndarray) -> np.ndarray:
    """swap_sides for each half: ``values`` (T, N, ...) relabelled by ``upper`` (N,) where
    ``flips`` (T, 2) bool says the upper body was swapped and by ``legs`` where the legs were."""
    return swap_sides(swap_sides(values, flips[:, 0], upper), flips[:, 1], legs)


def swap_sides(values: np.ndarray, mirrored: np.ndarray, permutation: np.ndarray) -> np.ndarray:
    """A float64 copy of per-frame ``values`` (T, N, ...) whose left/right labels are swapped in the
    ``mirrored`` frames (T,) bool: axis 1 reordered by ``permutation`` (N,) there (LEFT_RIGHT_SWAP
    for the 15 joints, landmarks.LANDMARK_SWAP for mediapipe's 33, [1, 0] for the two hands). The
    one place capture's label-flip fix relabels anything."""
    out = np.array(values, dtype=np.float64, copy=True)
    out[mirrored] = out[mirrored][:, permutation]
    return out


HINGE_JOINTS = tuple(JOINT_INDEX[n] for n in ("l_elbow", "r_elbow", "l_knee", "r_knee"))

MIRROR = np.diag([-1.0, 1.0, 1.0])  # reflection through the body's sagittal plane
_MIRROR_BASIS = np.diag([1.0, -1.0, -1.0])  # = -MIRROR: how a left basis maps to a right one
FORWARD = np.array([0.0, 0.0, 1.0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _hinge_basis(upper: np.ndarray, lower_dir_sign: float, lower: np.ndarray | None = None) -> np.ndarray:
    """Basis whose x column is a hinge axis perpendicular to the limb ``upper``: the plane in
    which the rest limb is bent (``lower``: the next segment) when it is visibly bent, otherwise
    the plane of ``upper`` and forward.

    ``lower_dir_sign`` = +1 for elbows (flexion bends forward) and -1 for knees (backward)."""
    axis = _unit(np.cross(upper, FORWARD)) * lower_dir_sign
    if lower is not None:
        bend = np.cross(upper, lower)
        if np.linalg.norm(bend) > np.sin(np.radians(2)) * np.linalg.norm(upper) * np.linalg.norm(lower):
            bend = _unit(bend)
            axis = bend if bend.dot(axis) >= 0 else -bend
    along = _unit(upper - axis * axis.dot(upper))
    return np.stack([axis, along, np.cross(axis, along)], axis=1)


def _left_limb_bases(joints: np.ndarray, side: dict[str, int]) -> dict[str, np.ndarray]:
    """DoF bases of one limb set, computed as if it were the left side."""
    upper_arm = joints[side["elbow"]] - joints[side["shoulder"]]
    forearm = joints[side["wrist"]] - joints[side["elbow"]]
    thigh = joints[side["knee"]] - joints[side["hip"]]
    shank = joints[side["ankle"]] - joints[side["knee"]]
    elbow = _hinge_basis(upper_arm, 1.0, forearm)
    wrist = _hinge_basis(forearm, 1.0)
    # wrist: flex about the elbow's hinge axis, deviation about the axis across hand and hinge
    flex = elbow[:, 0] - forearm * elbow[:, 0].dot(forearm) / forearm.dot(forearm)
    flex = _unit(flex) if np.linalg.norm(flex) > 1e-9 else wrist[:, 0]
    dev = _unit(np.cross(forearm, flex))
    wrist = np.stack([flex, dev, np.cross(flex, dev)], axis=1)
    knee = _hinge_basis(thigh, -1.0, shank)
    ankle = np.stack([np.array([1.0, 0, 0]), FORWARD, np.cross([1.0, 0, 0], FORWARD)], axis=1)
    return {"elbow": elbow, "wrist": wrist, "knee": knee, "ankle": ankle}


def dof_bases(rest_joints: np.ndarray) -> np.ndarray:
    """(15, 3, 3) DoF bases for a template's rest joints (15, 3) in the body frame.

    A right limb's basis is the left formula applied to the mirrored right limb, mapped back by
    ``-MIRROR`` (a proper rotation): then ``R_right = MIRROR · R_left · MIRROR`` for equal angles.
    """
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    bases = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
    for prefix, flip in (("l_", np.eye(3)), ("r_", _MIRROR_BASIS)):
        idx = {k: JOINT_INDEX[prefix + k] for k in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")}
        pts = rest_joints if prefix == "l_" else rest_joints @ MIRROR.T
        for name in ("shoulder", "hip"):
            bases[idx[name]] = flip
        for name, basis in _left_limb_bases(pts, idx).items():
            bases[idx[name]] = flip @ basis
    return bases


# --- rotations (numpy via scipy; torch for training and differentiable refinement) -------------


def quat_to_rotmat(quats):
    """wxyz unit quaternions (..., 4) -> rotation matrices (..., 3, 3); numpy or torch."""
    if _is_torch(quats):
        import torch

        q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        w, x, y, z = q.unbind(-1)
        rows = [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ]
        return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)
    q = np.asarray(quats, dtype=np.float64)
    mats = Rotation.from_quat(q.reshape(-1, 4)[:, [1, 2, 3, 0]]).as_matrix()
    return mats.reshape(*q.shape[:-1], 3, 3)


def rotmat_to_quat(mats: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> wxyz unit quaternions (..., 4) with w >= 0.

    The matrices must be rotations (products of rotations are): scipy's re-orthogonalizing
    SVD is skipped, which makes this ~10x faster on long motions."""
    m = np.asarray(mats, dtype=np.float64)
    q = Rotation.from_matrix(m.reshape(-1, 3, 3), assume_valid=True).as_quat()[:, [3, 0, 1, 2]]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(*m.shape[:-2], 4)


def rotvec_to_rotmat(rotvecs: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) radians -> rotation matrices (..., 3, 3)."""
    r = np.asarray(rotvecs, dtype=np.float64)
    return Rotation.from_rotvec(r.reshape(-1, 3)).as_matrix().reshape(*r.shape[:-1], 3, 3)


def rotmat_to_rotvec(mats: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> rotation vectors (..., 3) radians."""
    m = np.asarray(mats, dtype=np.float64)
    return Rotation.from_matrix(m.reshape(-1, 3, 3)).as_rotvec().reshape(*m.shape[:-2], 3)


def rotation_from_covariance(H: np.ndarray) -> np.ndarray:
    """The rotations R (..., 3, 3) maximizing tr(R H) for cross-covariances H (..., 3, 3) =
    Σ w a bᵀ, i.e. best mapping the a's onto the b's (Kabsch: SVD, reflections excluded)."""
    U, _, Vt = np.linalg.svd(H)
    V, Ut = np.swapaxes(Vt, -1, -2), np.swapaxes(U, -1, -2)
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[..., 2, 2] = np.sign(np.linalg.det(V @ Ut))
    return V @ D @ Ut


def minimal_rotations(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotations (T, 3, 3) turning the unit vector a (3,), or each of the unit
    vectors a (T, 3), onto the unit vectors b (T, 3); half a turn about an axis perpendicular
    to a where b is opposite to it."""
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis, axis=-1), np.sum(a * b, axis=-1)
    perpendicular = np.cross(a, np.eye(3)[np.argmin(np.abs(a), axis=-1)])
    perpendicular /= np.linalg.norm(perpendicular, axis=-1, keepdims=True)
    axis = np.where((s > 1e-9)[:, None], axis / np.maximum(s, 1e-12)[:, None], perpendicular)
    return rotvec_to_rotmat(axis * np.arctan2(s, c)[:, None])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions (..., 4), broadcasting: the rotation b, then a."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def hemisphere_continuous(quats: np.ndarray) -> np.ndarray:
    """Flip quaternions (T, ..., 4) so each is in the hemisphere of its predecessor in time."""
    q = np.array(quats, dtype=np.float64, copy=True)
    if len(q) < 2:
        return q
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q[1:] *= flips[..., None]
    return q


def _is_torch(x) -> bool:
    return type(x).__module__.startswith("torch")


def _axis_rotmats(angles, axis: int):
    """Rotation matrices (..., 3, 3) about coordinate axis 0/1/2 by ``angles`` (...)."""
    if _is_torch(angles):
        import torch

        c, s = torch.cos(angles), torch.sin(angles)
        one, zero = torch.ones_like(angles), torch.zeros_like(angles)
        stack = torch.stack
    else:
        c, s = np.cos(angles), np.sin(angles)
        one, zero = np.ones_like(angles), np.zeros_like(angles)
        stack = np.stack
    if axis == 0:
        rows = [one, zero, zero, zero, c, -s, zero, s, c]
    elif axis == 1:
        rows = [c, zero, s, zero, one, zero, -s, zero, c]
    else:
        rows = [c, -s, zero, s, c, zero, zero, zero, one]
    return stack(rows, -1).reshape(*angles.shape, 3, 3)


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A capture skeleton with a template's bone lengths.

    ``rest_joints`` (15, 3): rest joint positions in the body frame, metres (pelvis need not be
    at the origin; FK puts the pelvis at the root translation).
    """

    rest_joints: np.ndarray
    bases: np.ndarray = field(init=False)
    #: (30,) each hinge's flexion in the rest pose (radians, + = flexed), 0 for other DoF
    rest_bend: np.ndarray = field(init=False)

    def __post_init__(self):
        rest = np.asarray(self.rest_joints, dtype=np.float64)
        if rest.shape != (NUM_JOINTS, 3) or not np.all(np.isfinite(rest)):
            raise ValueError(f"rest_joints must be a finite (15, 3) array, got {rest.shape}")
        object.__setattr__(self, "rest_joints", rest)
        object.__setattr__(self, "bases", dof_bases(rest))
        object.__setattr__(self, "rest_bend", self._rest_bend())

    def _rest_bend(self) -> np.ndarray:
        """(30,) flexion of each hinge DoF in the rest pose (radians, + = flexed); 0 elsewhere."""
        bend = np.zeros(NUM_DOF)
        for j in HINGE_JOINTS:
            child = PARENTS.index(j)
            upper = self.rest_joints[j] - self.rest_joints[PARENTS[j]]
            lower = self.rest_joints[child] - self.rest_joints[j]
            axis = self.bases[j][:, 0]
            bend[JOINT_DOF_START[j]] = np.arctan2(axis.dot(np.cross(upper, lower)), upper.dot(lower))
        return bend

    @property
    def lower(self) -> np.ndarray:
        """(30,) lower joint limits relative to this skeleton's rest pose (radians)."""
        return DOF_LOWER - self.rest_bend

    @property
    def upper(self) -> np.ndarray:
        """(30,) upper joint limits relative to this skeleton's rest pose (radians)."""
        return DOF_UPPER - self.rest_bend

    names = JOINT_NAMES
    parents = PARENTS

    @property
    def offsets(self) -> np.ndarray:
        """(15, 3) rest offsets from each joint's parent (the root's is zero), metres."""
        parent_pos = self.rest_joints[np.maximum(np.array(PARENTS), 0)]
        off = self.rest_joints - parent_pos
        off[0] = 0.0
        return off

    @property
    def bone_lengths(self) -> np.ndarray:
        """(15,) length of the bone from each joint's parent to it (0 for the root), metres."""
        return np.linalg.norm(self.offsets, axis=-1)

    # -- joint angles <-> local rotations ------------------------------------------------------
    def local_rotations(self, theta):
        """Joint angles (..., 30) -> local rotations (..., 15, 3, 3); the root's is identity."""
        torch_mode = _is_torch(theta)
        if torch_mode:
            import torch

            bases = torch.as_tensor(self.bases, dtype=theta.dtype, device=theta.device)
            eye = torch.eye(3, dtype=theta.dtype, device=theta.device).expand(*theta.shape[:-1], 3, 3)
        else:
            theta = np.asarray(theta, dtype=np.float64)
            bases = self.bases
            eye = np.broadcast_to(np.eye(3), (*theta.shape[:-1], 3, 3))
        mats = [eye]
        for j in range(1, NUM_JOINTS):
            start, n = JOINT_DOF_START[j], JOINT_NUM_DOF[j]
            r = _axis_rotmats(theta[..., start], 0)
            for k in range(1, n):
                r = r @ _axis_rotmats(theta[..., start + k], k)
            mats.append(bases[j] @ r @ bases[j].T)
        if torch_mode:
            return torch.stack(mats, dim=-3)
        return np.stack(mats, axis=-3)

    def angles_to_quats(self, theta, root_rotvec) -> np.ndarray:
        """M⁻¹: joint angles (..., 30) + root rotation vector (..., 3) -> quats (..., 15, 4) wxyz."""
        local = np.array(self.local_rotations(theta))
        local[..., 0, :, :] = rotvec_to_rotmat(root_rotvec)
        return rotmat_to_quat(local)

    def quats_to_angles(self, quats) -> tuple[np.ndarray, np.ndarray]:
        """M: quats (..., 15, 4) wxyz -> (joint angles (..., 30), root rotation vector (..., 3)).

        Exact for rotations the DoF can express; otherwise the nearest expressible rotation
        (Euler projection for 2-DoF joints, the twist about the axis for hinges). Not clipped.
        """
        q = np.asarray(quats, dtype=np.float64)
        lead = q.shape[:-2]
        mats = quat_to_rotmat(q).reshape(-1, NUM_JOINTS, 3, 3)
        theta = np.zeros((mats.shape[0], NUM_DOF))
        for j in range(1, NUM_JOINTS):
            start, n = JOINT_DOF_START[j], JOINT_NUM_DOF[j]
            in_basis = self.bases[j].T @ mats[:, j] @ self.bases[j]
            if n == 1:
                qb = rotmat_to_quat(in_basis)
                theta[:, start] = 2.0 * np.arctan2(qb[:, 1], qb[:, 0])
            else:
                euler = Rotation.from_matrix(in_basis).as_euler("XYZ")
                theta[:, start : start + n] = euler[:, :n]
        theta = (theta + np.pi) % (2 * np.pi) - np.pi
        root = rotmat_to_rotvec(mats[:, 0])
        return theta.reshape(*lead, NUM_DOF), root.reshape(*lead, 3)

    # -- forward kinematics --------------------------------------------------------------------
    def forward(self, local_rotations, root_t):
        """FK: local rotations (..., 15, 3, 3) (index 0 = root's global rotation) and root
        translation (..., 3) -> (joint positions (..., 15, 3), global rotations (..., 15, 3, 3)).

        Works on numpy arrays and (differentiably) on torch tensors."""
        torch_mode = _is_torch(local_rotations)
        if torch_mode:
            import torch

            offsets = torch.as_tensor(self.offsets, dtype=local_rotations.dtype, device=local_rotations.device)
            stack = torch.stack
        else:
            local_rotations = np.asarray(local_rotations, dtype=np.float64)
            root_t = np.asarray(root_t, dtype=np.float64)
            offsets = self.offsets
            stack = np.stack
        glob = [local_rotations[..., 0, :, :]]
        pos = [root_t]
        for j in range(1, NUM_JOINTS):
            p = PARENTS[j]
            pos.append(pos[p] + (glob[p] @ offsets[j][:, None])[..., 0])
            glob.append(glob[p] @ local_rotations[..., j, :, :])
        return stack(pos, -2), stack(glob, -3)

    def joints_from_angles(self, theta, root_rotvec, root_t) -> np.ndarray:
        """Joint positions (..., 15, 3) for joint angles (..., 30), root rotation vector (..., 3)
        and root translation (..., 3)."""
        local = np.array(self.local_rotations(theta))
        local[..., 0, :, :] = rotvec_to_rotmat(root_rotvec)
        return self.forward(local, root_t)[0]

    def joints_from_quats(self, quats, root_t):
        """Joint positions (..., 15, 3) for quats (..., 15, 4) wxyz and root translation (..., 3)."""
        return self.forward(quat_to_rotmat(quats), root_t)[0]

    def quats_from_joints(self, joints: np.ndarray, stiffness: float = 0.002) -> np.ndarray:
        """Inverse kinematics on bone directions: joint positions (T, 15, 3) (any bone lengths,
        the root's orientation in their frame) -> quats (T, 15, 4) wxyz whose FK on this
        skeleton points the bones the way the positions do. Joint by joint from the root, in
        the parent's frame: the minimal swing turning the first child bone onto its target
        (exact), then the twist about it that best turns the other child bones (pelvis: the
        hips; neck: the right shoulder) onto theirs, pulled towards none by ``stiffness`` x
        their squared lengths, which settles a twist the bones can hardly show. Single-child
        joints get their swing only, leaf joints (wrists, ankles) stay at rest; non-finite
        frames give the rest pose."""
        joints = np.asarray(joints, dtype=np.float64)
        T = len(joints)
        finite = np.isfinite(joints).all(axis=(1, 2))
        joints = np.where(finite[:, None, None], joints, self.rest_joints)
        offsets = self.offsets
        local = np.broadcast_to(np.eye(3), (T, NUM_JOINTS, 3, 3)).copy()
        glob = np.empty_like(local)
        for j in range(NUM_JOINTS):
            children = [c for c in range(NUM_JOINTS) if PARENTS[c] == j]
            parent = glob[:, PARENTS[j]] if j else np.broadcast_to(np.eye(3), (T, 3, 3))
            if children:
                d = joints[:, children] - joints[:, j : j + 1]
                d = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
                target = np.einsum("tji,tcj->tci", parent, d)  # unit directions, the parent's frame
                rest = offsets[children] / np.maximum(np.linalg.norm(offsets[children], axis=-1, keepdims=True), 1e-12)
                swing = minimal_rotations(rest[0], target[:, 0])
                if len(children) > 1:
                    axis = target[:, 0]
                    moved = np.einsum("tij,cj->tci", swing, offsets[children[1:]])
                    aim = target[:, 1:] * self.bone_lengths[children[1:], None]
                    cos = (moved * aim).sum((-1, -2)) + stiffness * (self.bone_lengths[children[1:]] ** 2).sum()
                    sin = (axis[:, None] * np.cross(moved, aim)).sum((-1, -2))
                    swing = rotvec_to_rotmat(axis * np.arctan2(sin, cos)[:, None]) @ swing
                local[:, j] = swing
            glob[:, j] = parent @ local[:, j]
        return rotmat_to_quat(local)
