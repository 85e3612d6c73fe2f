"""A reference session's camera calibration, read from the files calibration tools write:

- TOML: pose2sim's ``Calib*.toml``, anipose's and Caliscope's ``config.toml`` (one table per
  camera: ``matrix``, ``distortions``, ``rotation`` as a Rodrigues vector or a 3x3 matrix,
  ``translation`` in metres, ``size``; world -> camera);
- Qualisys ``.qca.txt`` (core/model/camera.load_qualisys_calibration);
- OpenCV FileStorage YAML/XML as EasyMocap writes them: ``intri.yml`` (``names``, ``K_NAME``,
  ``dist_NAME``) with its ``extri.yml`` beside it (``R_NAME`` Rodrigues or ``Rot_NAME``,
  ``T_NAME``), or both in one file.

Every reader returns OpenCV-convention cameras (world -> camera, metres) by name, and
save_calibration writes pose2sim's TOML (what a session build keeps of a calibration it made).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.model.camera import Camera, load_qualisys_calibration
from ..core.util.files import atomic_write_text

#: the file names a session folder's calibration may have (the first found is read)
CALIBRATION_PATTERNS = ("*.toml", "*.qca.txt", "intri.yml", "intri.yaml", "*calib*.yml", "*calib*.yaml", "*calib*.xml")


def load_calibration(path: str | Path) -> dict[str, Camera]:
    """The cameras of a calibration file, by name (see the module docstring). FileNotFoundError,
    or ValueError naming the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such calibration file")
    name = path.name.lower()
    try:
        if name.endswith(".qca.txt"):
            return load_qualisys_calibration(path)
        if name.endswith(".toml"):
            return _load_toml(path)
        if name.endswith((".yml", ".yaml", ".xml")):
            return _load_opencv(path)
    except (KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"{path}: not a readable calibration ({type(exc).__name__}: {exc})") from None
    raise ValueError(f"{path}: not a calibration format we read (.toml, .qca.txt, OpenCV .yml/.xml)")


def _camera(name: str, K, dist, rotation, translation, size) -> Camera:
    import cv2

    rotation = np.asarray(rotation, float)
    R = rotation.reshape(3, 3) if rotation.size == 9 else cv2.Rodrigues(rotation.reshape(3, 1))[0]
    width, height = (int(round(float(v))) for v in np.asarray(size, float).ravel()[:2])
    t = np.asarray(translation, float).ravel()[:3]
    return Camera(K=np.asarray(K, float).reshape(3, 3), width=width, height=height, R=R, t=t,
                  dist=np.asarray(dist, float).ravel(), name=name)  # fmt: skip


def _load_toml(path: Path) -> dict[str, Camera]:
    import tomllib

    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable TOML file ({exc})") from None
    cams = {}
    for key, table in data.items():
        if not isinstance(table, dict) or "matrix" not in table:
            continue  # [metadata], a Caliscope [charuco] table, ...
        name = str(table.get("name", key))
        dist = table.get("distortions", table.get("distortion", []))
        cams[name] = _camera(name, table["matrix"], dist, table["rotation"], table["translation"], table["size"])
    if not cams:
        raise ValueError(f"{path}: no camera tables (with 'matrix', 'rotation', 'translation', 'size') in this TOML")
    return cams


def _load_opencv(path: Path) -> dict[str, Camera]:
    import cv2

    intrinsics = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not intrinsics.isOpened():
        raise ValueError(f"{path}: not a readable OpenCV FileStorage file")
    extri = path.with_name(path.name.replace("intri", "extri"))
    extrinsics = cv2.FileStorage(str(extri), cv2.FILE_STORAGE_READ) if extri != path and extri.is_file() else intrinsics
    names_node = intrinsics.getNode("names")
    names = [names_node.at(i).string() for i in range(names_node.size())] if not names_node.empty() else []
    if not names:
        raise ValueError(f"{path}: no 'names' list (EasyMocap's intri.yml layout: names, K_NAME, dist_NAME)")
    cams = {}
    for name in names:
        K = intrinsics.getNode(f"K_{name}").mat()
        dist = intrinsics.getNode(f"dist_{name}").mat()
        R = extrinsics.getNode(f"Rot_{name}").mat()
        if R is None:
            R = extrinsics.getNode(f"R_{name}").mat()
        T = extrinsics.getNode(f"T_{name}").mat()
        size = intrinsics.getNode(f"size_{name}").mat()
        if K is None or R is None or T is None:
            raise ValueError(f"{path}: camera {name!r} lacks K_{name}, R_{name}/Rot_{name} or T_{name}")
        if size is None:  # EasyMocap keeps no size: the principal point's double, which undistortion needs only roughly
            size = np.array([2 * K[0, 2], 2 * K[1, 2]])
        cams[name] = _camera(name, K, np.zeros(0) if dist is None else dist, R, T, size)
    return cams


def save_calibration(cameras: dict[str, Camera], path: str | Path, error_px: float | None = None) -> Path:
    """Write ``cameras`` as pose2sim's calibration TOML (Rodrigues rotations, metres;
    ``error_px``: the calibration's reprojection error, kept in [metadata]); atomically."""
    import cv2

    def row(values) -> str:
        return "[ " + ", ".join(f"{float(v):.10g}" for v in np.asarray(values, float).ravel()) + "]"

    lines = []
    for name, cam in cameras.items():
        K = cam.K
        lines += [f"[{_table_name(name)}]", f'name = "{name}"', f"size = {row([cam.width, cam.height])}",
                  f"matrix = [ {row(K[0])}, {row(K[1])}, {row(K[2])}]",
                  f"distortions = {row(cam.dist if cam.dist.size else np.zeros(4))}",
                  f"rotation = {row(cv2.Rodrigues(cam.R)[0])}", f"translation = {row(cam.t)}",
                  "fisheye = false", ""]  # fmt: skip
    lines += ["[metadata]", "adjusted = false", f"error = {float(error_px or 0.0):.6g}", ""]
    return atomic_write_text(path, "\n".join(lines))


def _table_name(name: str) -> str:
    safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in name)
    return safe or "cam"


def reprojection_error(cameras: list[Camera], points: np.ndarray, pixels: np.ndarray, weights: np.ndarray,
                       statistic: str = "rms") -> float:  # fmt: skip
    """The weighted RMS reprojection error (px) of world points (T, J, 3) against each view's
    undistorted pixels (V, T, J, 2), weights (V, T, J) (0: not seen); ``statistic`` 'median
    frame': the median over frames of each frame's weighted RMS (a few frames whose detections
    disagree, as on a flip, do not make a right calibration look wrong; a wrong one is wrong on
    every frame)."""
    T = len(points)
    err, total = np.zeros(T), np.zeros(T)
    for cam, px, w in zip(cameras, pixels, weights, strict=True):
        d = np.linalg.norm(cam.project(points) - px, axis=-1)
        w = np.where(np.isfinite(d) & (w > 0), w, 0.0)
        err += (w * np.nan_to_num(d) ** 2).sum(-1)
        total += w.sum(-1)
    if statistic == "median frame":
        seen = total > 0
        return float(np.median(np.sqrt(err[seen] / total[seen]))) if seen.any() else float("nan")
    if statistic != "rms":
        raise ValueError(f"statistic must be 'rms' or 'median frame', got {statistic!r}")
    return float(np.sqrt(err.sum() / total.sum())) if total.sum() > 0 else float("nan")
