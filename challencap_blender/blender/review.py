"""Reviewing a capture in Blender: its per-frame trust as an animated custom property of the
armature (a curve in the Graph Editor), a timeline marker on the worst frame of each doubtful
stretch, Previous / Next Doubtful Frame, and the capture's report for the panel
(core/pipeline/trust.py computes all of it)."""

from __future__ import annotations

import json

import bpy
import numpy as np

from ..core.io.motion import Motion
from ..core.pipeline.trust import DOUBTFUL, capture_report, doubtful_stretches

#: the armature's animated trust (0-1) and its JSON report
TRUST_PROPERTY = "challencap_trust"
REPORT_PROPERTY = "challencap_report"
#: our timeline markers' names start with this (a new capture or Refine Again replaces them)
MARKER_PREFIX = "doubtful"


def add_trust(arm_obj, channels, frames: np.ndarray, motion: Motion, write_fcurve) -> None:
    """The motion's trust keyed on ``arm_obj`` as TRUST_PROPERTY in the action's ``channels``
    (bake._ChannelBag) at scene ``frames`` (T,), and its report as REPORT_PROPERTY."""
    if "trust" not in motion.extras:
        return
    arm_obj[TRUST_PROPERTY] = 1.0
    arm_obj.id_properties_ui(TRUST_PROPERTY).update(
        min=0.0, max=1.0, description=f"how far to trust each frame of the capture (under {DOUBTFUL}: doubtful)"
    )
    write_fcurve(channels.new(f'["{TRUST_PROPERTY}"]', 0, "ChallenCap"), frames, np.asarray(motion.extras["trust"]))
    arm_obj[REPORT_PROPERTY] = json.dumps(capture_report(motion))


def mark_doubtful_frames(scene, motion: Motion, frame_start: int = 1) -> list:
    """Our markers of ``scene`` replaced by one per doubtful stretch of ``motion`` (its worst
    frame, named 'doubtful 0.23'), its rows at scene frames ``frame_start`` on; returns them."""
    for marker in [m for m in scene.timeline_markers if m.name.startswith(MARKER_PREFIX)]:
        scene.timeline_markers.remove(marker)
    if "trust" not in motion.extras:
        return []
    trust = np.asarray(motion.extras["trust"], float)
    return [
        scene.timeline_markers.new(f"{MARKER_PREFIX} {trust[worst]:.2f}", frame=frame_start + worst)
        for _, _, worst in doubtful_stretches(trust)
    ]


def report_of(obj) -> dict | None:
    """The capture report an armature carries (REPORT_PROPERTY), or None."""
    text = obj.get(REPORT_PROPERTY) if obj is not None else None
    return json.loads(text) if text else None


class CHALLENCAP_OT_doubtful_frame(bpy.types.Operator):
    """Jump to the previous or next frame the capture doubts (its timeline markers)"""

    bl_idname = "challencap.doubtful_frame"
    bl_label = "Doubtful Frame"
    bl_options = {"REGISTER"}

    direction: bpy.props.EnumProperty(
        items=[("NEXT", "Next", "the next doubtful frame"), ("PREVIOUS", "Previous", "the previous doubtful frame")],
        default="NEXT",
    )

    def execute(self, context):
        scene = context.scene
        frames = sorted(m.frame for m in scene.timeline_markers if m.name.startswith(MARKER_PREFIX))
        now = scene.frame_current
        ahead = [f for f in frames if f > now] if self.direction == "NEXT" else [f for f in frames if f < now][::-1]
        if not ahead:
            where = "after" if self.direction == "NEXT" else "before"
            self.report({"INFO"}, f"no doubtful frame {where} this one")
            return {"CANCELLED"}
        scene.frame_set(ahead[0])
        return {"FINISHED"}


classes = (CHALLENCAP_OT_doubtful_frame,)
