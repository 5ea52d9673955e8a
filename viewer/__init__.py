"""The interactive pose-viewer window (uses scale_render and smplpix)."""
