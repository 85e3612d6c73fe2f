"""FBX scans through Blender's own importer (the one format trimesh cannot read)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def mesh_arrays(obj, evaluated: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """World-space vertices (V, 3) and triangles (F, 3) of a mesh object: with its modifiers
    applied, or (``evaluated=False``) of its own mesh data, in its own vertex order."""
    import bpy

    if not evaluated:
        mesh = obj.data
        mesh.calc_loop_triangles()
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", tris)
        M = np.array(obj.matrix_world)
        return co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3], tris.reshape(-1, 3)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        mesh.calc_loop_triangles()
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", tris)
    finally:
        evaluated.to_mesh_clear()
    M = np.array(obj.matrix_world)
    v = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
    return v, tris.reshape(-1, 3)


def read_fbx_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """All meshes of an FBX file merged, in Blender's world (Z up, metres with unit scale),
    imported into a temporary scene that is removed afterwards."""
    import bpy

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"scan not found: {path}")
    scene = bpy.data.scenes.new("challencap_scan_import")
    window_scene = bpy.context.window.scene if bpy.context.window else None
    try:
        if bpy.context.window:
            bpy.context.window.scene = scene
        before = set(bpy.data.objects)
        bpy.ops.import_scene.fbx(filepath=str(path))
        new = [o for o in bpy.data.objects if o not in before]
        parts = [mesh_arrays(o) for o in new if o.type == "MESH"]
        if not parts:
            raise ValueError(f"{path.name}: the FBX file has no mesh")
        offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
        vertices = np.concatenate([v for v, _ in parts])
        faces = np.concatenate([f + o for (_, f), o in zip(parts, offsets, strict=False)])
        for o in new:
            bpy.data.objects.remove(o, do_unlink=True)
        return vertices, faces
    finally:
        if window_scene is not None:
            bpy.context.window.scene = window_scene
        bpy.data.scenes.remove(scene)


def scan_readers() -> dict:
    """The scan readers Blender adds to rigging's own (trimesh) formats: FBX."""
    return {".fbx": read_fbx_mesh}
