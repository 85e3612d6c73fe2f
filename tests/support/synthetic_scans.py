"""Synthetic scans for tests and benchmarks: anny bodies of chosen phenotype and pose, re-meshed
by Blender (voxel remesh, decimation) so their topology is nothing like anny's, optionally with
a clothing-like offset layer, noise and holes. Also returns the ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from challencap_blender.core.model.body import (
    ANNY_JOINT_BONES,
    anny_capture_weights,
    anny_model,
    capture_joints_from_bones,
)
from challencap_blender.rigging.scan import vertex_normals


@dataclass
class SyntheticScan:
    """In anny's frame (Z up, facing -Y), metres: the scan mesh and the true posed body."""

    vertices: np.ndarray
    faces: np.ndarray
    true_vertices: np.ndarray
    true_faces: np.ndarray
    true_weights: np.ndarray
    true_joints: np.ndarray


def posed_anny(phenotype: dict[str, float], pose: str = "A"):
    """anny's vertices, faces, capture weights and capture joints for a phenotype, A or T pose."""
    import torch

    from challencap_blender.rigging.fit_body import POSE_BONES, T_POSE, _pose_dict, _posed_heads

    model = anny_model()
    rv = torch.zeros(len(POSE_BONES), 3, dtype=model.dtype)
    if pose == "T":
        for bone, v in T_POSE.items():
            rv[POSE_BONES.index(bone)] = torch.tensor(v, dtype=model.dtype)
    with torch.no_grad():
        out = model(
            pose_parameters=_pose_dict(model, rv),
            phenotype_kwargs={k: torch.tensor([v], dtype=model.dtype) for k, v in phenotype.items()},
        )
        heads = _posed_heads(out).numpy()
    labels = list(model.bone_labels)
    joints = capture_joints_from_bones({b: heads[labels.index(b)] for b in ANNY_JOINT_BONES.values()})
    return (out["vertices"][0].numpy(), model.get_triangular_faces().cpu().numpy(), anny_capture_weights(model), joints)


def remesh(vertices: np.ndarray, faces: np.ndarray, voxel_size: float | None, decimate: float | None = None,
           subdivide: int = 0):  # fmt: skip
    """Blender voxel remesh (``voxel_size`` None: none), optional collapse decimation, then
    ``subdivide`` levels of simple subdivision, of a triangle mesh."""
    import bpy

    from challencap_blender.blender.scan_import import mesh_arrays

    mesh = bpy.data.meshes.new("synthetic_scan")
    mesh.from_pydata(vertices.tolist(), [], faces.tolist())
    obj = bpy.data.objects.new("synthetic_scan", mesh)
    bpy.context.scene.collection.objects.link(obj)
    try:
        if voxel_size:
            mod = obj.modifiers.new("remesh", "REMESH")
            mod.mode, mod.voxel_size, mod.use_smooth_shade = "VOXEL", voxel_size, True
        if decimate:
            dec = obj.modifiers.new("decimate", "DECIMATE")
            dec.ratio = decimate
        if subdivide:
            sub = obj.modifiers.new("subdivide", "SUBSURF")
            sub.subdivision_type, sub.levels = "SIMPLE", subdivide
        return mesh_arrays(obj)
    finally:
        bpy.data.objects.remove(obj, do_unlink=True)
        bpy.data.meshes.remove(mesh)


def make_scan(
    phenotype: dict[str, float],
    pose: str = "A",
    voxel_size: float = 0.01,
    decimate: float | None = None,
    cloth: float = 0.0,
    noise: float = 0.0,
    holes: int = 0,
    seed: int = 0,
) -> SyntheticScan:
    """A synthetic scan. ``cloth`` (m): the torso, upper arms and thighs pushed out along their
    normals like a garment; ``noise`` (m): Gaussian jitter; ``holes``: patches of ~4 cm removed."""
    rng = np.random.default_rng(seed)
    v, f, w, joints = posed_anny(phenotype, pose)
    shell = v.copy()
    if cloth:
        from challencap_blender.core.model.skeleton import JOINT_INDEX

        clothed = w[
            :, [JOINT_INDEX[j] for j in ("pelvis", "spine", "neck", "l_hip", "r_hip", "l_shoulder", "r_shoulder")]
        ].sum(1)
        shell = v + cloth * np.clip(clothed, 0, 1)[:, None] * vertex_normals(v, f)
    sv, sf = remesh(shell, f, voxel_size, decimate)
    if noise:
        sv = sv + rng.normal(0, noise, sv.shape)
    if holes:
        centres = sv[rng.choice(len(sv), holes, replace=False)]
        tri_centre = sv[sf].mean(1)
        keep = np.ones(len(sf), bool)
        for c in centres:
            keep &= np.linalg.norm(tri_centre - c, axis=1) > 0.02
        sf = sf[keep]
    return SyntheticScan(sv, sf, v, f, w, joints)


def stylized_humanoid(units_tall: float = 10.0, head: float = 1.8, legs: float = 0.55):
    """A cartoon-proportioned character from the average anny body: the head ``head`` times as
    large about the neck, the legs ``legs`` times as long below the hips, the whole ``units_tall``
    file units tall (no unit of length), Z up. Returns (vertices, faces, joints (15, 3) in the
    same units: the true neck, hips, knees... moved with the mesh)."""
    from challencap_blender.core.model.skeleton import JOINT_INDEX

    v, f, _, joints = posed_anny(dict.fromkeys(("gender", "age", "muscle", "weight", "height", "proportions"), 0.5))
    neck = joints[JOINT_INDEX["neck"]]
    hip_z = joints[[JOINT_INDEX["l_hip"], JOINT_INDEX["r_hip"]], 2].mean()

    def styled(p):
        p = p.copy()
        k = np.clip((p[:, 2] - neck[2]) / 0.06, 0, 1)[:, None]  # 0 below the neck, 1 a little above it
        p = neck + (p - neck) * (1 + (head - 1) * k)
        low = p[:, 2] < hip_z
        p[low, 2] = hip_z - legs * (hip_z - p[low, 2])
        return p

    v, joints = styled(v), styled(joints)
    floor, scale = v[:, 2].min(), units_tall / np.ptp(v[:, 2])
    return (v - [0, 0, floor]) * scale, f, (joints - [0, 0, floor]) * scale
