"""HybridNet training: losses, data, loop (pure torch; never imports bpy)."""
