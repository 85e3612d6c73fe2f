"""ChallenCap for Blender: monocular capture of challenging human motion.

As a Blender add-on, ``register``/``unregister`` install the operators (bpy modules are imported
only then); as a Python package, ``challencap_blender.core`` and ``challencap_blender.rigging``
are plain libraries and ``python -m challencap_blender`` the command line.
"""


def register():
    from .blender import addon

    addon.register()


def unregister():
    from .blender import addon

    addon.unregister()
