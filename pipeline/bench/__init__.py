"""Benchmarks: ``python -m pipeline bench`` (run.py) and the LAMMPS peer (lammps.py, scene.py)."""
from .run import add_arguments, main

__all__ = ["add_arguments", "main"]
