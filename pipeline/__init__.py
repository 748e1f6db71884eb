"""Reproducible DEM pipeline for the periodic biaxial test and its void-cell slip fields."""
__version__ = "0.1.0"
