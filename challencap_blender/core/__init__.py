"""Pure numpy/scipy/torch core of ChallenCap; never imports bpy or mathutils."""
