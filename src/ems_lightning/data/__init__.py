"""Data: datasets, image preprocessing and 2D orientation maps."""
