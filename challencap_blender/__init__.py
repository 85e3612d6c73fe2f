"""ChallenCap for Blender: monocular capture of challenging human motion.

As a Blender add-on, ``register``/``unregister`` install the operators (bpy modules are imported
only then); as a Python package, ``challencap_blender.core`` and ``challencap_blender.rigging``
are plain libraries and ``python -m challencap_blender`` the command line.
"""

__version__ = "0.1.0"  # also in pyproject.toml and addon_manifest.toml (a test keeps them equal)


def register():
    from .blender import addon

    addon.register()


def unregister():
    from .blender import addon

    addon.unregister()
