"""A reference session: the paper's sparse-view and unpaired references, from the user.

A session is a folder holding 2-4 videos of one performance (any names; the views), and
optionally:

- a calibration file (references/calibration.py's formats), or ``calibration/intrinsics/VIEW/``
  (board photos or a video per view) with ``calibration/extrinsics/VIEW.png`` (the board lying
  still, seen by every view) and the board's size (``--board``); with neither, the views are
  calibrated from the performer (references/selfcal.py);
- marker mocap of that kind of motion: ``*.bvh``, ``*.c3d`` (references/c3d_markers.py) or
  ``*.fbx`` (read through Blender: blender/mocap_fbx.py) anywhere in the folder. A folder of mocap
  alone (no videos) is a session of unpaired references only (L_adv, no L_sv).

training/sessions.build_session turns it into training takes for HybridNet (training/dataset.TakeSet), one per
view, as the synthetic takes are made: each view captured as a user captures it (its initial
fit and calibrated confidence: the network's input; BlazePose's world joints: the world map),
the views synchronized from the performer's motion (references/sync.py) unless told they are,
and the multi-view fit of all of them (Q_sv, on the robust triangulation) in that view's
camera frame; the mocap retargeted as marker references (L_adv).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.model.camera import Camera
from .board import VIDEO_SUFFIXES
from .calibration import CALIBRATION_PATTERNS, load_calibration

MIN_VIEWS, MAX_VIEWS = 2, 4
#: frames where at least two views see this many confident joints count as seen together
SHARED_JOINTS = 8
#: the multi-view fit's reprojection error on the median frame, as a share of the image diagonal,
#: over which the calibration is taken to be wrong (the real 4-view demo, rightly calibrated: 22.8 px
#: RMS, 1.0 %: BlazePose's hips and shoulders are not the same body points from every side; rendered
#: flips, rightly calibrated, reach 2-4 % RMS on the frames whose detections disagree)
MAX_SESSION_ERROR = 0.02
#: the mocap files a session reads
MOCAP_SUFFIXES = (".bvh", ".c3d", ".fbx")
TAKES_FILE, SESSION_FILE, CALIBRATION_FILE = "takes.npz", "session.json", "calibration.toml"


@dataclass(frozen=True)
class BuildOptions:
    """How a session is built: ``board`` ('COLSxROWS@MM', for calibration/ board images),
    ``synchronized`` (the clips start together: no offsets searched), ``max_offset_s`` (the
    largest offset searched), ``min_seconds`` (the shortest session), ``frames`` (a range
    'A:B' of the reference view's frames, after synchronization; '' all)."""

    board: str | None = None
    synchronized: bool = False
    max_offset_s: float = 5.0
    min_seconds: float = 2.0
    frames: str = ""


@dataclass
class Session:
    """A session folder's parts: its views' videos (sorted by name), its calibration file or
    board folder (or neither), its mocap files."""

    folder: Path
    videos: list[Path]
    calibration: Path | None = None
    board_dir: Path | None = None
    mocap: list[Path] = field(default_factory=list)

    @property
    def names(self) -> list[str]:
        return [v.stem for v in self.videos]


def find_session(folder: str | Path) -> Session:
    """The Session in ``folder``; FileNotFoundError, or ValueError saying what it lacks."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such session folder")
    videos = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES)
    mocap = sorted(p for p in folder.rglob("*") if p.suffix.lower() in MOCAP_SUFFIXES)
    if not videos and mocap:  # unpaired references only
        return Session(folder, [], None, None, mocap)
    if len(videos) < MIN_VIEWS:
        raise ValueError(f"{folder}: a reference session needs {MIN_VIEWS}-{MAX_VIEWS} videos of the same "
                         f"performance from different sides (or mocap files alone); it has {len(videos)}")  # fmt: skip
    if len(videos) > MAX_VIEWS:
        raise ValueError(f"{folder}: {len(videos)} videos; a session takes {MIN_VIEWS}-{MAX_VIEWS} views")
    calibration = _calibration_file(folder) or _calibration_file(folder / "calibration")
    board_dir = folder / "calibration" if (folder / "calibration" / "intrinsics").is_dir() else None
    return Session(folder, videos, calibration, board_dir, mocap)


def _calibration_file(folder: Path) -> Path | None:
    """The first calibration file in ``folder`` (CALIBRATION_PATTERNS' order), or None."""
    if not folder.is_dir():
        return None
    return next((p for pattern in CALIBRATION_PATTERNS for p in sorted(folder.glob(pattern))), None)


def session_cameras(session: Session, options: BuildOptions) -> tuple[list[Camera] | None, str, float | None]:
    """The views' cameras in the videos' order, how they were found ('file NAME' or 'board'),
    and the board's reprojection error (px; None for a file); (None, ...) where the session has
    neither, for self-calibration. A calibration's cameras are matched to the videos by name,
    else in order where they are as many. ValueError otherwise."""
    if session.calibration is not None:
        cams = load_calibration(session.calibration)
        return _match_cameras(cams, session), f"file {session.calibration.name}", None
    if session.board_dir is not None:
        from .board import calibrate_with_board, parse_board, read_images

        if not options.board:
            raise ValueError(f"{session.board_dir}: board images need the board's size: --board COLSxROWS@SQUARE_MM")
        board = parse_board(options.board)
        intrinsics, extrinsics = {}, {}
        for name in session.names:
            source = session.board_dir / "intrinsics" / name
            intrinsics[name] = read_images(source) if source.exists() else []
            ext = next(iter(sorted((session.board_dir / "extrinsics").glob(f"{name}.*"))), None)
            if ext is not None:
                extrinsics[name] = read_images(ext)[0]
        cams, error = calibrate_with_board(intrinsics, extrinsics, board)
        return [cams[n] for n in session.names], "board", error
    return None, "self-calibration from the performer", None


def _match_cameras(cams: dict[str, Camera], session: Session) -> list[Camera]:
    names = session.names
    by_name = {k.lower(): c for k, c in cams.items()}
    if all(n.lower() in by_name for n in names):
        return [by_name[n.lower()] for n in names]
    if len(cams) == len(names):
        return [cams[k] for k in sorted(cams)]
    raise ValueError(f"{session.calibration}: its cameras ({', '.join(cams)}) do not match the videos "
                     f"({', '.join(names)}) by name or by number")  # fmt: skip


def common_frames(offsets: list[float], lengths: list[int]) -> tuple[int, int]:
    """(first, stop) of the reference view's frames every view has, given each view's offset
    (its frame f shows the reference's f + offset, rounded) and its length."""
    first = max(int(round(o)) for o in offsets)
    stop = min(int(round(o)) + n for o, n in zip(offsets, lengths, strict=True))
    return max(first, 0), stop


def seen_together(confidence: np.ndarray, threshold: float = 0.3) -> np.ndarray:
    """(T,) frames where at least two views (confidence (T, V, 15)) each see SHARED_JOINTS joints."""
    return ((np.asarray(confidence) >= threshold).sum(-1) >= SHARED_JOINTS).sum(-1) >= 2


def write_report(out: Path, report: dict) -> Path:
    """session.json: what the build found (views, calibration, offsets, frames, errors)."""
    from ..core.util.files import atomic_write_text

    return atomic_write_text(out / SESSION_FILE, json.dumps(report, indent=1) + "\n")
