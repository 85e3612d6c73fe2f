"""Scan -> rigged template, and the rig file (``RIG.npz``).

RIG.npz (in the scan's own axes, metres): vertices (V, 3), faces (F, 3), weights (V, 15),
joints (15, 3), joint_names (15,), to_body (3, 3) and to_body_offset (3,) mapping the scan's
axes to the capture body frame (x left, y up, z forward), report (JSON text); and the scan
unposed to the canonical rest pose (anny's A-pose) in the body frame - rest_vertices (V, 3),
rest_joints (15, 3) - with rest_to_scan_quats (15, 4): each joint's local rotation (wxyz, body
frame) from the canonical rest to the scan's pose.

Captures use the canonical rest (``template()``): the joint-limit table and the motion's
angles are relative to it, whatever pose the performer was scanned in.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.model.body import ANNY_TO_BODY, Template
from ..core.model.skeleton import JOINT_NAMES
from ..core.util.files import atomic_write
from ..core.util.progress import CancelFn, ProgressFn, check_cancel, no_progress
from .fit_body import BodyFitOptions, fit_anny
from .scan import Scan, vertex_normals
from .transfer import CLOSEST_CHUNK, Surface, TransferOptions, transfer_weights


@dataclass(eq=False)
class RiggedScan:
    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    joints: np.ndarray
    to_body: np.ndarray
    to_body_offset: np.ndarray
    rest_vertices: np.ndarray
    rest_joints: np.ndarray
    rest_to_scan_quats: np.ndarray
    report: dict = field(default_factory=dict)

    def template(self, name: str = "scan") -> Template:
        """The capture template: the scan unposed to the canonical rest pose, body frame."""
        return Template(self.rest_vertices, self.faces, self.rest_joints, self.weights, name=name)

    def posed_template(self, name: str = "scan") -> Template:
        """The scan as scanned (its pose is the rest pose), in the body frame."""
        return Template(
            self.vertices @ self.to_body.T + self.to_body_offset,
            self.faces,
            self.joints @ self.to_body.T + self.to_body_offset,
            self.weights,
            name=name,
        )

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        with atomic_write(path) as tmp:
            np.savez_compressed(
                tmp,
                vertices=self.vertices,
                faces=self.faces,
                weights=self.weights,
                joints=self.joints,
                joint_names=np.array(JOINT_NAMES),
                to_body=self.to_body,
                to_body_offset=self.to_body_offset,
                rest_vertices=self.rest_vertices,
                rest_joints=self.rest_joints,
                rest_to_scan_quats=self.rest_to_scan_quats,
                report=np.array(json.dumps(self.report)),
            )
        return path

    @classmethod
    def load(cls, path: str | Path) -> RiggedScan:
        with np.load(path, allow_pickle=False) as d:
            if "to_body" not in d:
                raise ValueError(f"{path}: not a rig file (no to_body)")
            return cls(
                d["vertices"],
                d["faces"],
                d["weights"],
                d["joints"],
                d["to_body"],
                d["to_body_offset"],
                d["rest_vertices"],
                d["rest_joints"],
                d["rest_to_scan_quats"],
                json.loads(str(d["report"])),
            )


def rig_scan(
    scan: Scan,
    fit: BodyFitOptions | None = None,
    transfer: TransferOptions | None = None,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
) -> RiggedScan:
    """Fit anny to the scan, transfer its weights, and take the skeleton from the fitted body.
    ``progress('fit body', done, total)`` after every fitting step, then ``progress('transfer
    weights', done, total)`` through the weight transfer (minutes on a scan of millions of
    vertices); ``cancel`` is checked at each (CancelledError, nothing kept)."""
    progress = progress or no_progress

    def report(stage: str, done: int, total: int) -> None:
        check_cancel(cancel)
        progress(stage, done, total)

    to_anny = scan.to_anny
    body = fit_anny(scan.person_vertices @ to_anny.T, fit, report)
    check_cancel(cancel)
    # the fitted body back in the scan's axes
    body_vertices = body.vertices @ to_anny
    joints = body.joints @ to_anny
    weights, accepted = transfer_weights(
        Surface(scan.vertices, scan.faces, vertex_normals(scan.vertices, scan.faces)),
        Surface(body_vertices, body.faces, vertex_normals(body_vertices, body.faces)),
        body.weights,
        transfer,
        lambda done, total: report("transfer weights", done, total),
    )
    # scan axes -> anny canonical (undo the fit's rotation, keep metres) -> body frame
    to_body = ANNY_TO_BODY @ body.rotation.T @ to_anny
    to_body_offset = -ANNY_TO_BODY @ body.rotation.T @ body.translation
    rest_vertices, rest_joints, rest_quats = _unpose(scan, body, weights)
    report = dict(
        body.report,
        units=scan.units,
        up=scan.up,
        notes=scan.notes,
        scale=body.scale,
        phenotype=body.phenotype,
        accepted_fraction=float(accepted.mean()),
        vertices=int(len(scan.vertices)),
    )
    report["warnings"] = proportion_warnings(report)
    return RiggedScan(
        scan.vertices,
        scan.faces,
        weights,
        joints,
        to_body,
        to_body_offset,
        rest_vertices,
        rest_joints,
        rest_quats,
        report,
    )


#: a body fit further than this from the mesh on average (m), or fewer of its vertices weighted
#: directly than this share, says the character is not built like a person (human scans, clothed
#: and noisy, fit within 2 cm with over 80 % weighted directly: tests/rigging/test_rigging.py)
FAR_FROM_HUMAN_M = 0.03
FEW_ACCEPTED = 0.6


def proportion_warnings(report: dict) -> list[str]:
    """What to check on a character whose build the human body fit could not follow (big head,
    short legs...): rigged anyway, with the joints where the nearest human build has them."""
    if report["scan_to_body_mean_m"] <= FAR_FROM_HUMAN_M and report["accepted_fraction"] >= FEW_ACCEPTED:
        return []
    return [
        f"its proportions are far from a human's (the body fit lies {1000 * report['scan_to_body_mean_m']:.0f} mm "
        f"off on average, {100 * report['accepted_fraction']:.0f} % of the vertices took weights directly, the "
        "rest were inpainted): check the elbows, knees and neck in a bent pose"
    ]


def _unpose(scan: Scan, body, weights: np.ndarray):
    """The scan moved from its pose to the fitted body's canonical rest (inverse linear blend
    skinning with the transferred weights), in the body frame, metres; and the per-joint local
    rotations (15, 4) wxyz from that rest to the scan's pose."""
    from ..core.model.skeleton import PARENTS, rotmat_to_quat

    rest_vertices = np.empty_like(scan.vertices)
    for lo in range(0, len(rest_vertices), CLOSEST_CHUNK):  # (n, 4, 4) blends, bounded
        rows = slice(lo, lo + CLOSEST_CHUNK)
        q = scan.vertices[rows] @ scan.to_anny.T
        canonical = (q - body.translation) @ body.rotation / body.scale  # the fit's frame, unscaled
        blend = np.einsum("vj,jab->vab", weights[rows], body.joint_transforms)
        A, b = blend[:, :3, :3], blend[:, :3, 3]
        rest = np.linalg.solve(A, (canonical - b)[..., None])[..., 0]
        rest_vertices[rows] = body.scale * rest @ ANNY_TO_BODY.T
    rest_joints = body.scale * body.rest_joints @ ANNY_TO_BODY.T
    glob = ANNY_TO_BODY @ body.joint_transforms[:, :3, :3] @ ANNY_TO_BODY.T
    local = np.array([glob[j] if PARENTS[j] < 0 else glob[PARENTS[j]].T @ glob[j] for j in range(len(glob))])
    return rest_vertices, rest_joints, rotmat_to_quat(local)


def file_digest(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:20]


def rig_cache_dir() -> Path:
    """Where rigged scans are cached by file hash."""
    from ..core.util.paths import cache_root

    return cache_root() / "rigs"


#: readers for scan formats trimesh cannot open: suffix ('.fbx') -> reader(path) -> (vertices
#: (V, 3), faces (F, 3)) in metres, Z up. Blender's FBX importer is one (blender/scan_import.py);
#: the front ends pass it in, so rigging/ never imports Blender.
ScanReaders = dict[str, Callable[[Path], tuple[np.ndarray, np.ndarray]]]


def rig_file_cached(
    path: str | Path,
    units: str | None = None,
    up: str | None = None,
    progress: ProgressFn | None = None,
    readers: ScanReaders | None = None,
    cancel: CancelFn | None = None,
    height: float | None = None,
) -> RiggedScan:
    """Rig a scan file (``height``: scaled to stand that many metres tall first), reusing an
    earlier rig of the same bytes and options."""
    key = f"{file_digest(path)}_{units or 'auto'}_{up or 'auto'}" + (f"_h{height:g}" if height else "")
    cached = rig_cache_dir() / f"{key}.npz"
    if cached.is_file():
        return RiggedScan.load(cached)
    scan = load_any_scan(path, units, up, readers, height)
    rig = rig_scan(scan, progress=progress, cancel=cancel)
    cached.parent.mkdir(parents=True, exist_ok=True)
    rig.save(cached)
    return rig


def load_any_scan(
    path: str | Path, units: str | None = None, up: str | None = None, readers: ScanReaders | None = None,
    height: float | None = None, scale: float | None = None,
) -> Scan:  # fmt: skip
    """A scan from OBJ / PLY / glTF / GLB / STL / OFF (trimesh), or from a format one of
    ``readers`` opens (FBX through Blender's importer: the front ends pass it)."""
    from .scan import load_scan, normalize_scan

    suffix = Path(path).suffix.lower()
    reader = (readers or {}).get(suffix)
    if reader is not None:
        if not Path(path).is_file():
            raise FileNotFoundError(f"scan {path}: no such file")
        vertices, faces = reader(Path(path))
        return normalize_scan(vertices, faces, units or "m", up or "z", Path(path).name, height, scale)
    if suffix == ".fbx":
        raise ValueError(
            f"{path}: FBX scans are read through Blender's importer; pass it as a reader "
            "(the command line and the add-on do) or export the scan as OBJ/PLY/glTF"
        )
    return load_scan(path, units, up, height, scale)
