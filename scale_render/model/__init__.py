"""SCALE: the pose encoder, the shared patch decoder, articulation and the losses."""
