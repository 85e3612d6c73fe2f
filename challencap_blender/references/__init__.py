"""Marker-based references: mocap loaders (DeepMimic clips, BVH) retargeted onto the capture
skeleton. Pure numpy/scipy; never imports bpy."""
