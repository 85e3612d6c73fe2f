"""The References sub-panel's operators: Build (references build: a session folder made into
training takes), Train (train --finetune: the capture's weights fine-tuned on them) and Use (the
fine-tuned weights become the add-on's Weights preference). Build and Train run as background
jobs on the warm engine (worker.ENGINE), with progress and Esc, as Capture does."""

from __future__ import annotations

import tempfile
from pathlib import Path

import bpy

from .jobs import BackgroundJob, JobOperator


def _engine_job(function, kwargs: dict, name: str, prepare=None) -> BackgroundJob:
    """``function(**kwargs, progress=, cancel=)`` as a BackgroundJob: in the warm engine in the
    UI, in the job's thread in background mode; ``prepare(kwargs, scratch folder)`` first in the
    job's thread (the folder is removed after)."""
    from ..worker import ENGINE, child_environment, child_python

    child = not bpy.app.background and child_python() is not None
    env = child_environment() if child else None

    def work(progress, cancel):
        with tempfile.TemporaryDirectory(prefix="challencap-") as scratch:
            args = prepare(kwargs, Path(scratch)) if prepare else kwargs
            if child:
                return ENGINE.run(function, args, progress, cancel, env)
            return function(**args, progress=progress, cancel=cancel)

    return BackgroundJob(work, "ChallenCap", name)


def _folder(path: str, what: str) -> Path:
    if not path:
        raise ValueError(f"choose the {what} first")
    return Path(bpy.path.abspath(path))


def _with_fbx_as_bvh(kwargs: dict, scratch: Path) -> dict:
    """The Build's arguments with the session's FBX mocap converted to BVH by a background
    Blender (the artist's scene untouched)."""
    from .mocap_fbx import convert_session_fbx

    return {**kwargs, "mocap_bvh": convert_session_fbx(kwargs["folder"], scratch, in_background=True)}


class CHALLENCAP_OT_references_build(JobOperator, bpy.types.Operator):
    """Make the session folder's views (and mocap) into training takes for Train (in the background; Esc cancels)"""

    bl_idname = "challencap.references_build"
    bl_label = "Build"
    bl_options = {"REGISTER"}
    job_label = "Build References"

    def make_job(self, context) -> BackgroundJob:
        from ..references.session import BuildOptions, find_session
        from ..training.sessions import build_session

        s = context.scene.challencap
        session = _folder(s.references_session, "session folder")
        find_session(session)  # a folder without 2-4 videos: said now, not after a start
        options = BuildOptions(board=s.references_board or None)
        kwargs = {"folder": str(session), "out": str(_folder(s.references_out, "takes folder")), "options": options}
        return _engine_job(build_session, kwargs, "references", _with_fbx_as_bvh)

    def apply(self, context, job: BackgroundJob) -> tuple[set, str]:
        r = job.result
        if not r["views"]:
            return {"FINISHED"}, f"Built {len(r['mocap'])} mocap files ({r['marker_frames']} marker frames)"
        offsets = ", ".join(f"{v} {o:+.2f}" for v, o in zip(r["views"], r["offsets_frames"], strict=True))
        left_out = "".join(f"; left out {name}: {why}" for name, why in r.get("dropped_views", {}).items())
        return {"FINISHED"}, (f"Built {len(r['views'])} views, {r['seconds']:.1f} s (offsets in frames: {offsets}; "
                              f"reprojection {r['reprojection_error_px']:.1f} px){left_out}")  # fmt: skip


class CHALLENCAP_OT_references_train(JobOperator, bpy.types.Operator):
    """Fine-tune HybridNet (the add-on's Weights, or the shipped ones) on the built takes (Esc cancels)"""

    bl_idname = "challencap.references_train"
    bl_label = "Train"
    bl_options = {"REGISTER"}
    job_label = "Train"

    def make_job(self, context) -> BackgroundJob:
        from ..training.finetune import finetune
        from .props import preferences

        s = context.scene.challencap
        takes = _folder(s.references_out, "takes folder")
        if not (takes / "takes.npz").is_file():
            raise FileNotFoundError(f"{takes} has no takes.npz: Build the session first")
        prefs = preferences(context)
        base = bpy.path.abspath(prefs.weights) if prefs is not None and getattr(prefs, "weights", "") else None
        out = _folder(s.references_weights, "weights file")
        kwargs = {"base": base, "references": [str(takes)], "out": str(out)}
        return _engine_job(finetune, kwargs, "finetune")

    def apply(self, context, job: BackgroundJob) -> tuple[set, str]:
        r = job.result
        return {"FINISHED"}, (f"Fine-tuned: held-out L_sv {r['held_out_L_sv_before']:.4f} -> {r['held_out_L_sv']:.4f} "
                              "(press Use to capture with these weights)")  # fmt: skip


class CHALLENCAP_OT_references_use(bpy.types.Operator):
    """Capture with the fine-tuned weights from now on (sets the add-on's Weights preference)"""

    bl_idname = "challencap.references_use"
    bl_label = "Use"
    bl_options = {"REGISTER"}

    def execute(self, context):
        from ..core.hybridnet.network import read_weights
        from .props import preferences

        path = _folder(context.scene.challencap.references_weights, "weights file")
        try:
            read_weights(path)  # data only, and ours
        except (ValueError, FileNotFoundError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        prefs = preferences(context)
        if prefs is None:
            self.report({"ERROR"}, "the add-on's preferences are not available (is it enabled?)")
            return {"CANCELLED"}
        prefs.weights = str(path)
        self.report({"INFO"}, f"captures now use {path.name}")
        return {"FINISHED"}


classes = (CHALLENCAP_OT_references_build, CHALLENCAP_OT_references_train, CHALLENCAP_OT_references_use)
