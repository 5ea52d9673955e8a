"""smplpix: cameras, point rasterisers and the SMPLpix-style neural renderer.

Knows nothing of SCALE: it takes points, colours and cameras.
"""
