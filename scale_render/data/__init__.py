"""Training data: the packed SCALE format, synthetic outfits, cloth simulation, user scans."""
