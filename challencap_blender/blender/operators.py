"""The Rig Template operator and the armature it places on a rigged mesh. Rigging runs as a
BackgroundJob (blender/jobs.py): the UI never blocks, Esc cancels within a body-fit step and
leaves the scene unchanged; in background mode ``execute`` runs the same job synchronously."""

import bpy
import numpy as np
from mathutils import Matrix

from ..core.model.blender_space import BODY_TO_BLENDER
from .jobs import BackgroundJob, JobOperator


def scan_from_object(obj, height: float = 0.0):
    """A Scan of the object's own mesh (world space, Blender units: Z up, metres; ``height`` > 0:
    scaled to stand that many metres tall, for a character modelled at any size)."""
    from ..rigging.scan import normalize_scan
    from .scan_import import mesh_arrays

    vertices, faces = mesh_arrays(obj, evaluated=False)
    unit = bpy.context.scene.unit_settings.scale_length or 1.0
    if height > 0:
        return normalize_scan(vertices, faces, up="z", source=obj.name, height=height)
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


class CHALLENCAP_OT_rig_template(JobOperator, bpy.types.Operator):
    """Fit the body model to the selected mesh and rig it to the capture skeleton (Esc cancels)"""

    bl_idname = "challencap.rig_template"
    bl_label = "Rig Template"
    bl_options = {"REGISTER", "UNDO"}
    job_label = "Rig Template"

    max_influences: bpy.props.IntProperty(
        name="Max Influences", default=4, min=0, max=15, description="Weights kept per vertex (0: no limit)"
    )

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "MESH" and context.mode == "OBJECT"

    def make_job(self, context) -> BackgroundJob:
        from ..rigging.rig import rig_scan
        from ..rigging.transfer import TransferOptions

        obj = context.active_object
        scan = scan_from_object(obj, context.scene.challencap.template_height)  # bpy on the main thread
        transfer = TransferOptions(max_influences=self.max_influences or None)
        self._object_name = obj.name
        return BackgroundJob(
            lambda progress, cancel: rig_scan(scan, transfer=transfer, progress=progress, cancel=cancel),
            "Rig Template",
            "rig",
        )

    def apply(self, context, job: BackgroundJob) -> tuple[set, str]:
        obj = bpy.data.objects.get(self._object_name)
        if obj is None:
            return {"CANCELLED"}, "the mesh was deleted while it was being rigged"
        rig = job.result
        apply_rig(obj, rig)
        return {"FINISHED"}, (
            f"Rigged {obj.name}: {100 * rig.report['accepted_fraction']:.0f}% of vertices "
            "weighted from the fitted body, the rest inpainted"
        )


classes = (CHALLENCAP_OT_rig_template,)
