"""Scan -> rigged template: load and normalize a scan, fit the anny body to it, transfer skin
weights (closest points + harmonic inpainting). Pure numpy/scipy/torch; never imports bpy."""
