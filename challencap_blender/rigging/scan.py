"""Loading and normalizing scans: units, up axis, sanity checks.

Heuristics (each overridable):
  units: the longest bounding-box side is a person's height or arm span, 0.5-3 m. In file units
    it reads 0.5-3 -> metres, 50-300 -> centimetres, 500-3000 -> millimetres; anything else is
    an error asking for --units.
  up: of the y and z axes (the two conventions tools use), the longer extent is up (a standing
    person is taller than deep; in a T-pose the arm span lies along x). The +axis is up.
  facing: decided later, by fitting the body in four headings and keeping the best (fit_body).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

UNIT_SCALES = {"m": 1.0, "cm": 0.01, "mm": 0.001}
UP_AXES = ("y", "z", "-y", "-z", "x", "-x")
MIN_VERTICES = 500
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")


class ScanError(ValueError):
    """A mesh that cannot be a body scan (no faces, too few vertices, absurd size, ...)."""


@dataclass(eq=False)
class Scan:
    """A scan in metres, in its own axes: vertices (V, 3), faces (F, 3); ``to_anny`` (3, 3)
    rotates its axes so that up is +Z (anny's frame); ``units`` and ``up`` say what was used."""

    vertices: np.ndarray
    faces: np.ndarray
    units: str
    up: str
    to_anny: np.ndarray
    source: str = ""
    notes: list[str] = field(default_factory=list)
    person: np.ndarray | None = None  # (V,) bool: the vertices of the person (person_vertices); None: all

    @property
    def person_vertices(self) -> np.ndarray:
        """(n, 3) the vertices the body is fitted to: the person, without loose vertices and debris."""
        return self.vertices if self.person is None else self.vertices[self.person]

    @property
    def height(self) -> float:
        """The person's extent along the up axis, metres."""
        return float(np.ptp(self.person_vertices @ self.to_anny[2]))


#: a piece of the mesh beside the largest one is debris (a scrap of floor, a stand) unless at
#: least this share of its vertices lies within the largest one's box, grown by DEBRIS_MARGIN
DEBRIS_INSIDE = 0.5
DEBRIS_MARGIN = 0.05  # of the largest piece's longest side


def person_vertices(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) bool: the vertices of the person in a raw mesh (V, 3), (F, 3): those on triangles,
    in the largest connected piece or in pieces that sit mostly inside its bounding box
    (hair, shoes, a separate clothing layer); loose vertices and pieces away from it (a scrap
    of floor, scanner debris) are left out. Any winding, duplicated or non-manifold triangles."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    V = len(vertices)
    f = np.asarray(faces, np.int64)
    # two edges of each triangle connect all three corners; int32 and bool keep a scan of
    # millions of vertices in a few hundred MB
    index = np.int32 if V < 2**31 else np.int64
    rows = np.concatenate([f[:, 0], f[:, 1]]).astype(index)
    cols = np.concatenate([f[:, 1], f[:, 2]]).astype(index)
    graph = coo_matrix((np.ones(len(rows), bool), (rows, cols)), shape=(V, V))
    del rows, cols
    _, label = connected_components(graph, directed=False)
    used = np.zeros(V, bool)
    used[f.ravel()] = True
    sizes = np.bincount(label[used], minlength=label.max() + 1)
    main = label == int(np.argmax(sizes))
    lo, hi = vertices[main].min(0), vertices[main].max(0)
    grow = DEBRIS_MARGIN * float((hi - lo).max())
    inside = ((vertices >= lo - grow) & (vertices <= hi + grow)).all(1)
    share = np.bincount(label, weights=inside.astype(float), minlength=len(sizes)) / np.maximum(
        np.bincount(label, minlength=len(sizes)), 1
    )
    return used & (share[label] >= DEBRIS_INSIDE)


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) in file units and triangles (F, 3) of an OBJ / PLY / glTF / GLB / STL / OFF
    file (all meshes of a scene merged, with their node transforms applied)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"scan not found: {path}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ScanError(
            f"{path.name}: unsupported mesh format {path.suffix!r} here "
            f"(use {', '.join(MESH_SUFFIXES)}; FBX goes through Blender)"
        )
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for broken files
        raise ScanError(f"{path.name}: cannot read the mesh ({exc})") from None
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    return vertices, faces


def up_rotation(up: str) -> np.ndarray:
    """Rotation (3, 3) taking the ``up`` axis of a scan to +Z."""
    axis = {"x": 0, "y": 1, "z": 2}[up[-1]]
    sign = -1.0 if up.startswith("-") else 1.0
    target = np.zeros(3)
    target[axis] = sign
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(target, z)
    c = float(target @ z)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def normalize_scan(
    vertices: np.ndarray,
    faces: np.ndarray,
    units: str | None = None,
    up: str | None = None,
    source: str = "",
    height: float | None = None,
    scale: float | None = None,
) -> Scan:
    """Check a raw mesh and bring it to metres with a known up axis (module heuristics). A
    character in any units: ``height`` (m) scales it so it stands that tall along its up axis,
    or ``scale`` gives the metres per file unit; either replaces ``units``."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    name = source or "scan"
    if f.size == 0 or f.ndim != 2 or f.shape[1] != 3:
        raise ScanError(f"{name}: the mesh has no triangles (a point cloud is not a scan)")
    if len(v) < MIN_VERTICES:
        raise ScanError(f"{name}: only {len(v)} vertices; a body scan has thousands")
    if not np.isfinite(v).all():
        raise ScanError(f"{name}: vertex coordinates are not all finite")
    if f.min() < 0 or f.max() >= len(v):
        raise ScanError(f"{name}: faces index vertices that do not exist")
    notes = []
    person = person_vertices(v, f)
    if person.sum() < MIN_VERTICES:
        raise ScanError(f"{name}: only {int(person.sum())} vertices on its largest piece; a body scan has thousands")
    if not person.all():
        notes.append(f"left out of the body fit: {int((~person).sum())} loose or debris vertices (still weighted)")
    extent = float(np.ptp(v[person], axis=0).max())
    if height is not None or scale is not None:
        units, scale = _any_units(v[person], up, height, scale, name)
        notes.append(f"units: {scale:g} m per file unit ({units})")
    elif units is None:
        for unit, (lo, hi) in (("m", (0.5, 3.0)), ("cm", (50.0, 300.0)), ("mm", (500.0, 3000.0))):
            if lo <= extent <= hi:
                units = unit
                break
        else:
            raise ScanError(
                f"{name}: its longest side is {extent:g} file units - not a person in m, cm or mm; "
                "give the units (--units m|cm|mm), or its height (--height M) or scale (--scale M_PER_UNIT)"
            )
        notes.append(f"units: {units} (longest side {extent:g} file units)")
    elif units not in UNIT_SCALES:
        raise ScanError(f"units must be one of {', '.join(UNIT_SCALES)}, got {units!r}")
    v = v * (scale if scale is not None else UNIT_SCALES[units])
    size = float(np.ptp(v[person], axis=0).max())
    if not 0.3 <= size <= 3.5:
        raise ScanError(f"{name}: {size:.2f} m across in {units} - not a plausible person")
    if up is None:
        ext = np.ptp(v[person], axis=0)
        up = "y" if ext[1] >= ext[2] else "z"
        notes.append(f"up: +{up} (extents x {ext[0]:.2f}, y {ext[1]:.2f}, z {ext[2]:.2f} m)")
    elif up not in UP_AXES:
        raise ScanError(f"up must be one of {', '.join(UP_AXES)}, got {up!r}")
    return Scan(v, f, units, up, up_rotation(up), source, notes, None if person.all() else person)


def _any_units(points: np.ndarray, up: str | None, height: float | None, scale: float | None, name: str):
    """(label, metres per file unit) from a ``height`` (m, along the up axis: ``up``, or the
    longer of y and z) or a ``scale``; ValueError for both, or for a value that is not positive."""
    if height is not None and scale is not None:
        raise ScanError(f"{name}: give its height or its scale, not both")
    if scale is not None:
        if not scale > 0:
            raise ScanError(f"{name}: the scale must be positive (metres per file unit), got {scale}")
        return f"scale {scale:g}", float(scale)
    if not height > 0:
        raise ScanError(f"{name}: the height must be positive (metres), got {height}")
    ext = np.ptp(points, axis=0)
    axis = "xyz".index((up or ("y" if ext[1] >= ext[2] else "z")).lstrip("-"))
    return f"{ext[axis]:.3g} file units tall made {height:g} m", float(height / ext[axis])


def load_scan(
    path: str | Path, units: str | None = None, up: str | None = None, height: float | None = None,
    scale: float | None = None,
) -> Scan:  # fmt: skip
    """Read and normalize a scan file (see the module docstring for the heuristics)."""
    vertices, faces = read_mesh(path)
    return normalize_scan(vertices, faces, units, up, source=Path(path).name, height=height, scale=scale)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals (zero for unreferenced vertices)."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    del tri
    corners = faces.ravel()
    n = np.stack(
        [np.bincount(corners, np.repeat(fn[:, d], 3), minlength=len(vertices)) for d in range(3)], 1
    )  # fmt: skip
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
