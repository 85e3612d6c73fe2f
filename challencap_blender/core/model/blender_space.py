"""Pure maths for placing a capture in Blender's world (no bpy): the body frame's axes in
Blender, the ground frame of a capture, and the conversion of rotations to bone space.

Blender armature space: Z up, the character facing -Y (Blender's front view), its left at +X.
"""

from __future__ import annotations

import numpy as np

from .camera import CV_TO_BLENDER_CAMERA
from .skeleton import JOINT_INDEX, hemisphere_continuous, quat_multiply, rotmat_to_quat

#: body frame (x left, y up, z forward) -> Blender armature space (x, -z, y)
BODY_TO_BLENDER = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


def ground_camera_matrix(
    joints_cam: np.ndarray, foot_height: float = 0.0, ground_plane: np.ndarray | None = None
) -> np.ndarray:
    """Blender ``matrix_world`` (4, 4) of the capture camera such that the performer stands on
    Blender's ground plane (Z up) near the origin, with the camera looking along +Y.

    joints_cam (T, 15, 3): the capture in the OpenCV camera frame. With ``ground_plane`` (4,)
    [n, d] (the capture's, from its foot contacts: n·X + d = height over the ground, camera
    frame) that plane becomes Z = 0 and n becomes +Z, so the feet in contact stand on it.
    Without, "up" is the mean torso direction (pelvis -> neck) and the ground the
    2nd-percentile ankle height minus ``foot_height`` (the template's ankle height above its
    soles), metres."""
    pelvis, neck = joints_cam[:, JOINT_INDEX["pelvis"]], joints_cam[:, JOINT_INDEX["neck"]]
    if ground_plane is not None:
        plane = np.asarray(ground_plane, float)
        up = plane[:3] / np.linalg.norm(plane[:3])
        ground = -plane[3] / np.linalg.norm(plane[:3])
    else:
        torso = neck - pelvis
        up = np.mean(torso / np.maximum(np.linalg.norm(torso, axis=-1, keepdims=True), 1e-9), axis=0)
        if np.linalg.norm(up) < 0.3:  # rolling on the floor: no dominant torso direction
            up = np.array([0.0, -1.0, 0.0])
        up /= np.linalg.norm(up)
    view = np.array([0.0, 0.0, 1.0])
    forward = view - up * up.dot(view)
    if np.linalg.norm(forward) < 1e-6:  # camera looking straight down
        forward = np.array([0.0, -1.0, 0.0]) - up * up.dot([0.0, -1.0, 0.0])
    forward /= np.linalg.norm(forward)
    M = np.stack([np.cross(forward, up), forward, up])  # rows: world x, y, z in camera coords
    if ground_plane is None:
        ankles = joints_cam[:, [JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]]].reshape(-1, 3) @ up
        ground = np.percentile(ankles, 2) - foot_height
    centre = np.median(pelvis, axis=0)
    origin = centre - up * (centre.dot(up) - ground)
    out = np.eye(4)
    out[:3, :3] = M @ CV_TO_BLENDER_CAMERA
    out[:3, 3] = -M @ origin
    return out


def template_foot_height(template) -> float:
    """Ankle height above the soles of the rest template (m)."""
    ankle = template.joints[[JOINT_INDEX["l_ankle"], JOINT_INDEX["r_ankle"]], 1].mean()
    return float(ankle - template.vertices[:, 1].min())


def motion_foot_height(motion) -> float:
    """The capture template's ankle height above its soles (m): saved with the capture
    (``template_foot_height``); for motion files from before, 9 % of the legs' length."""
    if "template_foot_height" in motion.extras:
        return float(motion.extras["template_foot_height"])
    j = np.asarray(motion.rest_joints, float)
    leg = np.linalg.norm(j[JOINT_INDEX["l_knee"]] - j[JOINT_INDEX["l_hip"]])
    leg += np.linalg.norm(j[JOINT_INDEX["l_ankle"]] - j[JOINT_INDEX["l_knee"]])
    return 0.09 * float(leg)


def motion_camera_matrix(motion, foot_height: float | None = None) -> np.ndarray:
    """The capture camera's Blender matrix_world (4, 4) for a core.io.motion.Motion: the performer
    on the ground under the feet in contact where the capture found it (core/detect/contacts.py), else
    on the ground below the ankles (ground_camera_matrix)."""
    height = motion_foot_height(motion) if foot_height is None else foot_height
    return ground_camera_matrix(motion.joints3d(), height, motion.extras.get("ground_plane"))


def _bone_space_sides(bone_rest: np.ndarray, camera_matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The quaternions (15, 4) either side of a capture quat in its pose-bone value (bone_space_quats)."""
    A = BODY_TO_BLENDER
    world_from_cam = camera_matrix[:3, :3] @ CV_TO_BLENDER_CAMERA
    rest_t = np.swapaxes(bone_rest, -1, -2)
    left = rest_t @ A
    left[0] = rest_t[0] @ world_from_cam
    return rotmat_to_quat(left), rotmat_to_quat(A.T @ bone_rest)


def bone_space_quats(quats: np.ndarray, bone_rest: np.ndarray, camera_matrix: np.ndarray) -> np.ndarray:
    """Capture quats (T, 15, 4) -> pose-bone ``rotation_quaternion`` values (T, 15, 4) wxyz.

    bone_rest (15, 3, 3): each bone's rest rotation in armature space (``matrix_local``);
    camera_matrix (4, 4): the capture camera's Blender matrix_world (armature at identity).
    Local joints: R_b^T · A q A^T · R_b; the root: R_b^T · (world <- camera) · q_root · A^T · R_b,
    done as quaternion products (A = BODY_TO_BLENDER). Hemisphere-continuous over time."""
    left, right = _bone_space_sides(bone_rest, camera_matrix)
    local = quat_multiply(quat_multiply(left[None], quats), right[None])
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    return hemisphere_continuous(local)


def capture_quats_from_bone_space(local: np.ndarray, bone_rest: np.ndarray, camera_matrix: np.ndarray) -> np.ndarray:
    """bone_space_quats undone: pose-bone ``rotation_quaternion`` values (T, 15, 4) wxyz -> the
    capture's quats (T, 15, 4) (the root body -> camera), for the same ``bone_rest`` and
    ``camera_matrix``."""
    left, right = _bone_space_sides(bone_rest, camera_matrix)
    conjugate = np.array([1.0, -1.0, -1.0, -1.0])  # the inverse of a unit quaternion
    quats = quat_multiply(quat_multiply((left * conjugate)[None], np.asarray(local, float)), (right * conjugate)[None])
    return quats / np.linalg.norm(quats, axis=-1, keepdims=True)


def blender_world_to_camera(points_world: np.ndarray, camera_matrix_world: np.ndarray) -> np.ndarray:
    """camera_to_blender_world undone: points (..., 3) in Blender's world -> the OpenCV camera frame."""
    m = np.asarray(camera_matrix_world, dtype=np.float64)
    return ((np.asarray(points_world, dtype=np.float64) - m[:3, 3]) @ m[:3, :3]) @ CV_TO_BLENDER_CAMERA


def support_meshes(motion, camera_matrix: np.ndarray) -> list[tuple[str, np.ndarray, list[tuple[int, ...]]]]:
    """One mesh per support level of a capture (motion.npz's support_footprints), in Blender's
    world under ``camera_matrix`` (4, 4): the lowest level as a plane of its footprint, each
    higher one as a box from the lowest level up to its top (a box, a stage, a step). Returns
    [(name, vertices (n, 3) m, faces as vertex-index tuples)]; empty without levels."""
    from .camera import camera_to_blender_world

    if "support_footprints" not in motion.extras:
        return []
    corners = np.asarray(motion.extras["support_footprints"], float)
    out = []
    floor = None
    for k, quad in enumerate(corners):
        top = camera_to_blender_world(quad, camera_matrix)  # (4, 3)
        if floor is None:
            floor = float(top[:, 2].mean())
            out.append(("ChallenCap Ground", top, [(0, 1, 2, 3)]))
            continue
        bottom = top.copy()
        bottom[:, 2] = floor
        faces = [(0, 1, 2, 3), (7, 6, 5, 4), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0)]
        out.append((f"ChallenCap Level {k} ({top[:, 2].mean() - floor:.2f} m)", np.concatenate([top, bottom]), faces))
    return out
