"""Benchmarks: ``python -m pipeline bench`` (run.py) and the LAMMPS peer (lammps.py, scene.py)."""
from pipeline import share_numba_cache

share_numba_cache()  # before numba is imported: ``python -m pipeline.bench.table`` and the others, as the CLI

from .run import add_arguments, main  # noqa: E402

__all__ = ["add_arguments", "main"]
