"""``references build``: a reference session (references/session.py) made into HybridNet
training takes (here in training/, whose takes they are), written to an output folder only once everything succeeded:

- ``takes.npz`` (training/dataset.TakeSet): one take per view, its network input as capture
  makes it (initial fit, calibrated confidence, BlazePose's world joints) and its L_sv target
  (the multi-view fit in that view's camera frame), with the mocap as marker references;
- ``calibration.toml`` (pose2sim's format): the cameras used;
- ``session.json``: the views, how they were calibrated and synchronized (each view's offset,
  sub-frame, and its correlation), the frames kept and the multi-view fit's reprojection error.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.model.camera import Camera
from ..core.util.progress import CancelFn, ProgressFn, check_cancel, no_progress
from ..references.calibration import reprojection_error, save_calibration
from ..references.session import (
    CALIBRATION_FILE,
    MAX_SESSION_ERROR,
    SHARED_JOINTS,
    TAKES_FILE,
    BuildOptions,
    Session,
    common_frames,
    find_session,
    seen_together,
    session_cameras,
    write_report,
)


@dataclass
class View:
    """One view captured as a user captures it: its Observations (undistorted keypoints,
    calibrated confidence, world joints) and initial fit (quats (T, 15, 4), root_t (T, 3)) on
    its video's frames, and its frame rate."""

    name: str
    observations: object
    quats_init: np.ndarray
    root_t_init: np.ndarray
    fps: float
    camera: Camera | None = None


def capture_view(video: Path, camera: Camera | None, progress: ProgressFn | None = None,
                 cancel: CancelFn | None = None) -> View:  # fmt: skip
    """A view's capture up to the initial fit (capture's own path: person scan, detection,
    label flips, calibrated confidence), with the session's calibrated camera (None: capture's
    default, a phone's, for self-calibration)."""
    from ..core.pipeline.capture import capture
    from ..core.pipeline.options import CaptureOptions

    options = CaptureOptions.from_dict({"stages": "init", "silhouettes": False})
    result = capture(video, options, progress=progress, calibrated_camera=camera, cancel=cancel)
    seen = result.refine_inputs.observations
    extras = result.motion.extras
    return View(video.stem, seen, np.asarray(extras["quats_init"]), np.asarray(extras["root_t_init"]),
                float(result.video.fps) / max(result.frames.step, 1), result.camera)  # fmt: skip


def build_session(folder: str | Path, out: str | Path, options: BuildOptions | None = None,
                  progress: ProgressFn | None = None, cancel: CancelFn | None = None,
                  mocap_bvh: dict[str, str] | None = None) -> dict:  # fmt: skip
    """Build ``folder``'s session into ``out`` (see the module docstring); returns the report
    (session.json's contents). ``mocap_bvh``: {FBX file: the BVH Blender wrote of it}
    (blender/mocap_fbx.py). Nothing is written where it fails (ValueError saying why)."""
    options = options or BuildOptions()
    progress = progress or no_progress
    session = find_session(folder)
    files = [_readable_mocap(p, mocap_bvh or {}) for p in session.mocap]
    if not session.videos:
        return _build_mocap_only(session, files, Path(out), progress)
    cams, calibrated_by, calibration_error = session_cameras(session, options)
    views, cams, dropped = _captured_views(session, cams, progress, cancel)
    fps = _same_rate(views)
    offsets = _offsets(views, fps, options)
    first, stop = _frames(views, offsets, fps, options)
    kp, conf = _gathered(views, offsets, first, stop)
    together = int(seen_together(conf).sum())
    if together < options.min_seconds * fps / 2:
        need = options.min_seconds * fps / 2
        raise ValueError(f"{session.folder}: the views never see the performer together: {together} frames where "
                         f"two views each see {SHARED_JOINTS} joints (need {need:.0f})")  # fmt: skip
    from ..core.fit.monocular import fit_multiview
    from ..core.model.body import anny_template

    skeleton = anny_template().skeleton  # the body capture's initial fit and HybridNet run on
    if cams is None:  # neither a calibration file nor a board: the performer calibrates the views
        from ..references.selfcal import self_calibrate

        progress("self-calibration", 0, 1)
        cams, calibration_error = self_calibrate([v.camera for v in views], kp, conf, skeleton.bone_lengths)
        progress("self-calibration", 1, 1)
    progress("multi-view fit", 0, 1)
    sv = fit_multiview(skeleton, cams, kp, conf, cancel=cancel)
    progress("multi-view fit", 1, 1)
    joints = skeleton.joints_from_quats(sv.quats(skeleton), sv.root_t)
    seen = (cams, joints, kp.transpose(1, 0, 2, 3), conf.transpose(1, 0, 2))
    error, typical = reprojection_error(*seen), reprojection_error(*seen, statistic="median frame")
    limit = MAX_SESSION_ERROR * min(float(np.hypot(c.width, c.height)) for c in cams)
    if not typical <= limit:
        raise ValueError(f"calibration failed: the multi-view fit's reprojection error is {typical:.1f} px on the "
                         f"median frame (over {limit:.0f} px): the calibration does not fit these views, or a view's "
                         f"detections disagree with the others throughout")  # fmt: skip
    takes = _takes(session, views, cams, (sv.quats(skeleton), sv.root_t), [_rows(o, first, stop) for o in offsets],
                   skeleton)  # fmt: skip
    markers = _markers(files, skeleton, fps)
    cameras = dict(zip([v.name for v in views], cams, strict=True))
    report = {
        "format": "challencap-reference-session/1", "session": str(session.folder.resolve()),
        "views": [v.name for v in views], "dropped_views": dropped, "calibration": calibrated_by,
        "calibration_error_px": calibration_error,
        "fps": fps, "offsets_frames": [round(float(o), 3) for o in offsets],
        "frames": [int(first), int(stop)], "seconds": (stop - first) / fps,
        "reprojection_error_px": round(float(error), 3), "median_frame_error_px": round(float(typical), 3),
        "mocap": [p.name for p in session.mocap],
        "marker_frames": int(len(markers[0])),
    }  # fmt: skip
    _write(Path(out), takes, markers, cameras, report, calibration_error)
    return report


def _captured_views(session: Session, cams, progress: ProgressFn, cancel: CancelFn | None):
    """Each view captured (View), the cameras of those kept, and the views dropped because they
    show nobody ({view: why}); ValueError where fewer than two views are left."""
    from ..core.fit.monocular import NobodyToFitError
    from ..references.session import MIN_VIEWS

    views, kept, dropped = [], [], {}
    for k, video in enumerate(session.videos):
        progress("views", k, len(session.videos))
        try:
            views.append(capture_view(video, cams[k] if cams is not None else None, progress, cancel))
            kept.append(k)
        except NobodyToFitError as exc:
            dropped[video.stem] = str(exc)
    progress("views", len(session.videos), len(session.videos))
    check_cancel(cancel)
    if len(views) < MIN_VIEWS:
        said = "; ".join(f"{name}: {why}" for name, why in dropped.items())
        raise ValueError(f"{session.folder}: {len(views)} view(s) show the performer, a session needs {MIN_VIEWS} "
                         f"({said})")  # fmt: skip
    return views, [cams[k] for k in kept] if cams is not None else None, dropped


def _readable_mocap(path: Path, mocap_bvh: dict[str, str]) -> Path:
    """The file the session build reads for a mocap file: an FBX file's BVH."""
    if path.suffix.lower() != ".fbx":
        return path
    if str(path) not in mocap_bvh:
        raise ValueError(f"{path}: FBX mocap is read through Blender: build this session in Blender's References "
                         f"panel, or with the bpy module installed, or export the file as BVH")  # fmt: skip
    return Path(mocap_bvh[str(path)])


def _build_mocap_only(session: Session, files: list[Path], out: Path, progress: ProgressFn) -> dict:
    """A session of mocap files alone: unpaired marker references (no takes, no cameras)."""
    from ..core.model.body import anny_template
    from ..references.synthetic_takes import FPS

    progress("mocap", 0, 1)
    markers, marker_offsets = _markers(files, anny_template().skeleton, FPS)
    progress("mocap", 1, 1)
    report = {
        "format": "challencap-reference-session/1", "session": str(session.folder.resolve()), "views": [],
        "calibration": None, "fps": FPS, "mocap": [p.name for p in session.mocap], "marker_frames": int(len(markers)),
    }  # fmt: skip
    _write(out, [], (markers, marker_offsets), {}, report, None)
    return report


def _same_rate(views: list[View]) -> float:
    rates = [v.fps for v in views]
    if max(rates) > 1.01 * min(rates):
        shown = ", ".join(f"{v.name} {v.fps:g}" for v in views)
        raise ValueError(f"the views run at different frame rates ({shown} fps): re-encode them at one rate")
    return float(rates[0])


def _offsets(views: list[View], fps: float, options: BuildOptions) -> list[float]:
    """Each view's offset against the first (0 for synchronized views)."""
    if options.synchronized:
        return [0.0] * len(views)
    from ..references.sync import motion_signal, synchronize

    signals = [motion_signal(v.observations.keypoints, v.observations.confidence, fps) for v in views]
    return [o.frames for o in synchronize(signals, fps, options.max_offset_s)]


def _frames(views: list[View], offsets: list[float], fps: float, options: BuildOptions) -> tuple[int, int]:
    """The reference view's frames every view has, within ``options.frames``; ValueError under min_seconds."""
    from ..core.detect.video import parse_frame_range

    first, stop = common_frames(offsets, [len(v.quats_init) for v in views])
    if options.frames:
        wanted = parse_frame_range(options.frames, stop)
        first, stop = max(first, wanted.start), min(stop, wanted.stop)
    if stop - first < options.min_seconds * fps:
        raise ValueError(f"the session's views share {max(stop - first, 0) / fps:.2f} s of footage "
                         f"(need {options.min_seconds:g} s)")  # fmt: skip
    return first, stop


def _rows(offset: float, first: int, stop: int) -> np.ndarray:
    """A view's own rows showing the reference's frames first..stop-1."""
    return np.arange(first, stop) - int(round(offset))


def _gathered(views: list[View], offsets: list[float], first: int, stop: int):
    """keypoints (T, V, 15, 2) and confidence (T, V, 15) over the common frames."""
    kp = np.stack([v.observations.keypoints[_rows(o, first, stop)] for v, o in zip(views, offsets, strict=True)], 1)
    conf = np.stack([v.observations.confidence[_rows(o, first, stop)] for v, o in zip(views, offsets, strict=True)], 1)
    return np.asarray(kp, float), np.asarray(conf, float)


def _takes(session: Session, views, cams, fitted, rows_of, skeleton) -> list[dict]:
    """One training take per view: its input ``rows_of`` it, the multi-view fit ``fitted``
    (quats (T, 15, 4), root_t (T, 3), world frame) in its camera frame."""
    from ..core.hybridnet.network import align_hemisphere, canonical_hemisphere
    from ..references.synthetic_takes import _to_main

    takes = []
    quats_sv, root_t_sv = fitted
    for view, cam, rows in zip(views, cams, rows_of, strict=True):
        seen = view.observations
        q_init = canonical_hemisphere(view.quats_init[rows])
        q_sv, t_sv = _to_main(quats_sv, root_t_sv, cam)
        q_sv = align_hemisphere(canonical_hemisphere(q_sv), q_init)
        world = seen.world[rows] if seen.world is not None else np.full((len(rows), 15, 3), np.nan)
        takes.append({
            "quats_init": q_init, "conf": np.asarray(seen.confidence[rows], float),
            "root_t_init": view.root_t_init[rows], "quats_sv": q_sv, "root_t_sv": t_sv,
            "quats_gt": q_sv, "root_t_gt": t_sv, "visible": np.asarray(seen.confidence[rows]) >= 0.3,
            "world": np.asarray(world, float), "keypoints": np.asarray(seen.keypoints[rows], float),
            "rest_joints": skeleton.rest_joints, "clip": f"{session.folder.name}:{view.name}",
        })  # fmt: skip
    return takes


#: marker references made of each mocap file (each seen from another random camera and heading)
MARKERS_PER_FILE = 4


def _markers(files: list[Path], skeleton, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(M, 15, 4) the session's mocap ``files`` as unpaired marker references, as the shipped set makes
    them (synthetic_takes.marker_motion): retargeted onto the skeleton at ``fps``, each seen from
    a random main camera at a random heading, canonical hemisphere; and the offsets (n + 1,) of
    its n motions."""
    from ..core.hybridnet.network import canonical_hemisphere
    from ..references.retarget import retarget
    from ..references.synth import load_source
    from ..references.synthetic_takes import _to_main, camera_rig

    rng = np.random.default_rng(0)
    out = []
    runs = []
    for path in files:
        known = _known_runs(*load_source(bvh=path)[:3], fps, rng)
        if not known:
            raise ValueError(f"{path}: no stretch of a second or more where every joint is known")
        runs += [(path, run) for run in known]
    for path, joints in runs:
        for _ in range(MARKERS_PER_FILE):
            turn = rng.uniform(0, 2 * np.pi)
            c, s_ = np.cos(turn), np.sin(turn)
            turned = joints @ np.array([[c, 0, s_], [0, 1, 0], [-s_, 0, c]]).T
            motion = retarget(turned, skeleton, fps, name=path.stem)
            main = camera_rig(rng, skeleton.joints_from_quats(motion.quats, motion.root_t))[0]
            out.append(canonical_hemisphere(_to_main(motion.quats, motion.root_t, main)[0]))
    offsets = np.concatenate([[0], np.cumsum([len(m) for m in out])]).astype(np.int64)
    return (np.concatenate(out) if out else np.zeros((0, 15, 4))), offsets


def _known_runs(joints: np.ndarray, conf: np.ndarray, source_fps: float, fps: float, rng) -> list[np.ndarray]:
    """A mocap file's capture joints (T, 15, 3) resampled to ``fps``, as the runs of frames where
    every joint is known (a C3D file's long gaps split it), each a second or longer."""
    from ..references.augment import time_warp

    known = np.r_[False, (conf > 0).all(1), False].astype(int)
    edges = np.flatnonzero(np.diff(known))
    runs = [joints[a:b] for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= source_fps]
    return [time_warp(run, speed=source_fps / fps, wobble=0.0, rng=rng) for run in runs]


#: a session's take arrays' shapes after the frame axis (mocap-only sessions have none of them)
_TAKE_SHAPES = {"quats_init": (15, 4), "conf": (15,), "root_t_init": (3,), "quats_sv": (15, 4), "root_t_sv": (3,),
                "quats_gt": (15, 4), "root_t_gt": (3,), "visible": (15,), "world": (15, 3),
                "keypoints": (15, 2)}  # fmt: skip


def _write(out: Path, takes, markers, cameras: dict[str, Camera], report, calibration_error) -> None:
    """takes.npz (``markers``: (M, 15, 4) and their offsets), the ``cameras``' calibration.toml
    (none without cameras) and session.json into ``out``, all or none (written in a sibling
    folder, then moved)."""
    from .dataset import TakeSet

    lengths = [len(t["quats_init"]) for t in takes]
    data = TakeSet(
        {k: np.concatenate([t[k] for t in takes]) if takes else np.zeros((0, *shape), bool if k == "visible" else float)
         for k, shape in _TAKE_SHAPES.items()},
        np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        [t["clip"] for t in takes],
        np.stack([t["rest_joints"] for t in takes]) if takes else np.zeros((0, 15, 3)),
        *markers,
    )  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    try:
        data.save(staging / TAKES_FILE)
        if cameras:
            save_calibration(cameras, staging / CALIBRATION_FILE, calibration_error)
        write_report(staging, report)
        if out.exists():
            shutil.rmtree(out)
        staging.rename(out)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(out, 0o777 & ~umask)  # (mkdtemp made it private)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
