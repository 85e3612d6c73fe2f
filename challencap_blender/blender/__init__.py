"""Blender glue (bpy only here): armature, bake, camera/check renders, exports."""
