"""Operators. Long work runs in a worker thread polled by a modal timer, so the UI never
blocks; Esc cancels and leaves the scene unchanged. In background mode (``blender -b``,
scripts) ``execute`` runs the same work synchronously."""
import threading
from concurrent.futures import ThreadPoolExecutor

import bpy
import numpy as np
from mathutils import Matrix

from ..core.blender_space import BODY_TO_BLENDER


class RigCancelled(Exception):
    pass


def _scan_from_object(obj):
    """A Scan of the object's own mesh (world space, Blender units: Z up, metres)."""
    from ..rigging.scan import normalize_scan
    from .scan_import import mesh_arrays

    vertices, faces = mesh_arrays(obj, evaluated=False)
    unit = bpy.context.scene.unit_settings.scale_length or 1.0
    return normalize_scan(vertices * unit, faces, units="m", up="z", source=obj.name)


def apply_rig(mesh_obj, rig, collection=None):
    """Armature for a rigged scan, placed on the mesh in the world, and the mesh skinned to it."""
    from .armature import build_armature, skin_mesh

    unit = bpy.context.scene.unit_settings.scale_length or 1.0
    template = rig.posed_template(name=mesh_obj.name)  # the mesh stays as it is
    arm = build_armature(template, f"{mesh_obj.name}_rig", collection or mesh_obj.users_collection[0])
    # armature space = body frame turned by BODY_TO_BLENDER; world = to_body^T (body - offset)
    R = rig.to_body.T @ BODY_TO_BLENDER.T
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = -rig.to_body.T @ rig.to_body_offset
    M[:3, :] /= unit
    M[3, 3] = 1.0
    arm.matrix_world = Matrix(M.tolist())
    skin_mesh(mesh_obj, arm, rig.weights)
    arm["challencap_rig_report"] = str(rig.report)
    # the armature's rest is the scan's pose; captures are relative to the canonical A-pose
    arm["challencap_rest_to_scan_quats"] = rig.rest_to_scan_quats.ravel().tolist()
    return arm


class CHALLENCAP_OT_rig_template(bpy.types.Operator):
    """Fit the body model to the selected mesh and rig it to the capture skeleton"""

    bl_idname = "challencap.rig_template"
    bl_label = "Rig Template"
    bl_options = {"REGISTER", "UNDO"}

    max_influences: bpy.props.IntProperty(name="Max Influences", default=4, min=0, max=15,
                                          description="Weights kept per vertex (0: no limit)")

    _timer = None
    _future = None
    _cancel = None
    _progress = (0, 1)

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "MESH" and context.mode == "OBJECT"

    def _work(self, scan):
        from ..rigging.rig import rig_scan
        from ..rigging.transfer import TransferOptions

        def progress(stage, done, total):
            self._progress = (done, total)
            if self._cancel.is_set():
                raise RigCancelled()

        return rig_scan(scan, transfer=TransferOptions(max_influences=self.max_influences or None),
                        progress=progress)

    def execute(self, context):
        self._cancel = threading.Event()
        obj = context.active_object
        try:
            rig = self._work(_scan_from_object(obj))
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        apply_rig(obj, rig)
        self.report({"INFO"}, f"Rigged {obj.name}: {100 * rig.report['accepted_fraction']:.0f}% of vertices "
                              f"weighted from the fitted body, the rest inpainted")
        return {"FINISHED"}

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        try:
            scan = _scan_from_object(context.active_object)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self._object_name = context.active_object.name
        self._cancel = threading.Event()
        self._executor = ThreadPoolExecutor(max_workers=1)
        self._future = self._executor.submit(self._work, scan)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _finish(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        self._executor.shutdown(wait=False)

    def modal(self, context, event):
        if event.type == "ESC":
            self._cancel.set()
            self._finish(context)
            self.report({"WARNING"}, "Rig Template cancelled; nothing was changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        done, total = self._progress
        context.window_manager.progress_update(int(100 * done / max(total, 1)))
        context.workspace.status_text_set(f"Rig Template: fitting the body ({done}/{total}) - Esc to cancel")
        if not self._future.done():
            return {"RUNNING_MODAL"}
        self._finish(context)
        try:
            rig = self._future.result()
        except Exception as exc:  # shown to the user; the scene is untouched
            self.report({"ERROR"}, f"Rig Template failed: {exc}")
            return {"CANCELLED"}
        obj = bpy.data.objects.get(self._object_name)
        if obj is None:
            self.report({"ERROR"}, "the mesh was deleted while it was being rigged")
            return {"CANCELLED"}
        apply_rig(obj, rig)
        self.report({"INFO"}, f"Rigged {obj.name}")
        return {"FINISHED"}


classes = (CHALLENCAP_OT_rig_template,)
