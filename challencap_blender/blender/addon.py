"""register()/unregister() of the whole add-on: settings and preferences first, then the
operators and the panel (MolecularNodes-style: each module lists its classes)."""

import bpy

from . import capture_op, operators, props, references_op, review, ui

CLASSES = operators.classes + capture_op.classes + review.classes + references_op.classes + ui.classes


def register():
    props.register()
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
    props.unregister()
