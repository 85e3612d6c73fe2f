"""The package's version, alone in its module so that any layer can read it without importing the
package root (which registers the Blender add-on)."""

__version__ = "0.1.0"  # also in pyproject.toml, addon_manifest.toml and bl_info (a test keeps them equal)
