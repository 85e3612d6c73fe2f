"""Resolve a template spec to a capture Template: the one place that knows every source.

'anny' (the default body, shaped by the phenotype sliders), a saved Template (.npz), a rig file
(RIG.npz from ``rig``), or a scan (OBJ/PLY/glTF/GLB/STL/OFF through trimesh, rigged on the fly
and cached by file hash). Formats that need another reader - FBX through Blender's importer -
come in as ``scan_readers``: this module sits above core/ and rigging/ and below blender/, so
the front ends (cli, batch, the add-on) pass Blender's reader in.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .core.model.body import Template, anny_template
from .rigging.rig import RiggedScan, ScanReaders, rig_file_cached


def resolve_template(
    spec: str = "anny",
    phenotype: dict[str, float] | None = None,
    scan_readers: ScanReaders | None = None,
    progress=None,
    cancel=None,
    height: float = 0.0,
) -> Template:
    """The Template for ``spec`` (module docstring); ``phenotype`` the anny sliders (each in [0, 1])
    for 'anny'; ``scan_readers`` maps a suffix ('.fbx') to ``reader(path) -> (vertices (V, 3),
    faces (F, 3))`` in metres, Z up; ``progress``/``cancel`` reach the rigging of a scan, which
    ``height`` (m; 0: its own units) scales first (the template_height option)."""
    if spec == "anny":
        return anny_template(**(phenotype or {}))
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(f"template {spec!r}: no such file (use 'anny' for the default body)")
    if path.suffix.lower() == ".npz":
        import zipfile
        import zlib

        try:
            with np.load(path, allow_pickle=False) as data:
                is_rig = "to_body" in data
            if not is_rig:
                return Template.load(path)
            return RiggedScan.load(path).template(name=path.stem)
        except (OSError, ValueError, KeyError, EOFError, NotImplementedError, zipfile.BadZipFile, zlib.error) as exc:
            reason = str(exc).replace(str(path), "").strip(": ") or type(exc).__name__
            raise ValueError(
                f"{path}: not a ChallenCap template or rig file ({reason}); make one with `rig`, or use 'anny'"
            ) from None
    rig = rig_file_cached(path, readers=scan_readers, progress=progress, cancel=cancel, height=height or None)
    return rig.template(name=path.stem)


def template_resolver(
    phenotype: dict[str, float] | None = None, scan_readers: ScanReaders | None = None, progress=None, cancel=None,
    height: float = 0.0,
):  # fmt: skip
    """``resolve_template`` with these arguments bound: the ``spec -> Template`` callable that
    core.pipeline.capture takes."""
    return lambda spec: resolve_template(spec, phenotype, scan_readers, progress, cancel, height)
