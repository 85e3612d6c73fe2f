"""ChallenCap for Blender: monocular capture of challenging human motion.

As a Blender add-on, ``register``/``unregister`` install the operators (bpy modules are imported
only then); as a Python package, ``challencap_blender.core`` and ``challencap_blender.rigging``
are plain libraries and ``python -m challencap_blender`` the command line.
"""

from ._version import __version__

__all__ = ["__version__", "bl_info", "register", "unregister"]

#: the legacy add-on path (Blender before 4.2, or an add-on folder on the scripts path); 4.2 and
#: later install the extension zip, whose blender_manifest.toml replaces this
bl_info = {
    "name": "ChallenCap",
    "author": "ChallenCap for Blender developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar (N) > ChallenCap",
    "description": "Monocular capture of challenging human motion onto your own rig",
    "category": "Animation",
}


def register():
    from .blender import addon

    addon.register()


def unregister():
    from .blender import addon

    addon.unregister()
