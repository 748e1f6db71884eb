"""Small scenes and parsed arguments for the bench tests."""
import argparse

import numpy as np

from pipeline.bench import add_arguments
from pipeline.bench.scene import hex_scene


def bench_args(*extra):
    """``python -m pipeline bench`` arguments as the CLI parses them."""
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(list(extra))


def hex_bench_scene(n_side):
    """A bench-scene dict of an n_side x n_side hex packing (no contacts given: the engine finds them)."""
    pos, r, H = hex_scene(n_side, n_rows=n_side, seed=5, overlap=0.005)
    return dict(positions=pos, radii=r, cell=H, velocities=np.zeros_like(pos), spins=np.zeros(len(r)),
                contacts=None)
