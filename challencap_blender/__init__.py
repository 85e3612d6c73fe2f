"""ChallenCap for Blender."""
