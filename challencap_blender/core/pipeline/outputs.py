"""A capture's check outputs beside motion.npz: the overlay video, the contact sheet, the foot\ncontact plot."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from ..detect.video import iter_frames
from ..io.detections import REFINE_INPUTS
from ..util.files import atomic_write
from ..util.pipelining import prefetched
from ..util.progress import CancelFn, ProgressFn, check_cancel, no_progress
from .capture import CaptureResult


def motion_foot_heights(result: CaptureResult) -> tuple[np.ndarray, np.ndarray]:
    """The captured heel and toe points' heights (T, 4) m over the capture's ground plane, and
    their contact probabilities (T, 4)."""
    from ..optimize.ground import foot_offsets, motion_foot_positions

    m = result.motion
    points = motion_foot_positions(result.template.skeleton, m.quats, m.root_t, foot_offsets(result.template))
    plane = np.asarray(m.extras["ground_plane"], float)
    return points @ plane[:3] + plane[3], np.asarray(m.extras["contacts"], float)


def write_outputs(
    result: CaptureResult,
    out_dir: str | Path,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
    sheet_frames: int = 12,
    overlay_max_side: int = 1280,
) -> dict[str, Path]:
    """Write motion.npz, overlay.mp4 (fitted skeleton over the video, longer side at most
    ``overlay_max_side`` px), contact_sheet.png and, where the capture has foot contacts,
    foot_contacts.png (overlay.foot_contact_plot) into ``out_dir``. Each file appears only when
    complete; a cancel leaves earlier files of a previous run untouched."""
    import cv2

    from ..render.overlay import VideoWriter, contact_sheet, draw_skeleton, foot_contact_plot
    from ..util.images import fit_within

    progress = progress or no_progress
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    motion, camera = result.motion, result.camera
    joints_px = camera.project(motion.joints3d(), distort=True)
    T = len(motion)
    sheet_at = set(np.linspace(0, T - 1, min(sheet_frames, T)).round().astype(int).tolist())
    tiles = []
    writer = None
    try:
        progress("overlay", 0, T)
        decoded = prefetched(iter_frames(result.video.path, result.frames, rgb=False))  # decoding runs ahead
        with contextlib.closing(decoded):
            for t, (index, frame) in enumerate(decoded):
                if t >= T:
                    break
                check_cancel(cancel)
                drawn = draw_skeleton(
                    frame, joints_px[t], motion.keypoints2d[t], motion.keypoints_conf[t], label=f"frame {index}"
                )
                small = fit_within(drawn, overlay_max_side, fast=True)
                if writer is None:
                    writer = VideoWriter(out / "overlay.mp4", motion.fps, (small.shape[1], small.shape[0]))
                writer.write(small)
                if t in sheet_at:
                    tiles.append(small)
                progress("overlay", t + 1, T)
        if writer is None:
            raise ValueError("no frames to draw")
        if "contacts" in motion.extras and "ground_plane" in motion.extras:
            with atomic_write(out / "foot_contacts.png") as plot_tmp:
                levels = motion.extras.get("support_levels")
                plot = foot_contact_plot(
                    *motion_foot_heights(result), motion.fps, levels=None if levels is None else levels[:, 0],
                    flights=motion.extras.get("flight_phases"),
                )  # fmt: skip
                cv2.imwrite(str(plot_tmp), plot)
        # the motion last, so a complete motion.npz means a complete run
        with atomic_write(out / "contact_sheet.png") as sheet_tmp:
            cv2.imwrite(str(sheet_tmp), contact_sheet(tiles))
            writer.close(keep=True)
            writer = None
        if result.refine_inputs is not None:  # for Refine Again
            result.refine_inputs.save(out / REFINE_INPUTS)
        motion.save(out / "motion.npz")
    finally:
        if writer is not None:
            writer.close(keep=False)
    written = {"motion": out / "motion.npz", "overlay": out / "overlay.mp4", "contact_sheet": out / "contact_sheet.png"}
    if result.refine_inputs is not None:
        written["detections"] = out / REFINE_INPUTS
    if (out / "foot_contacts.png").exists() and "contacts" in motion.extras:
        written["foot_contacts"] = out / "foot_contacts.png"
    return written
