"""Test scenes for the benchmarks that do not need our DEM engine.

``hex_scene`` gives a slightly jittered triangular ("hexagonal") lattice of mildly polydisperse
discs in a rectangular periodic cell. Neighbour discs overlap by ``overlap * d50`` on average, so
almost every lattice bond is a contact (6 per disc) and no contact is large enough to blow the
scene apart. It is *not* a consolidated packing (the real bench passes one made by our engine); it
is a dense, stable, reproducible stand-in for tests and for timing.

Geometry (units: m):
  lattice spacing  a = d50 (1 - overlap)
  radii            r_i = (d50 / 2) (1 + polydispersity (u_i - 1/2)),  u_i ~ U(0, 1)
                   -> pair overlap r_i + r_j - a lies in d50 [overlap - p/2, overlap + p/2]
                      (before jitter), mean overlap * d50; with the defaults -1 % .. +3 % of d50
  rows             y_k = (k + 1/2) a sqrt(3)/2, odd rows shifted by a/2 in x
  cell             Lx = n_side a, Ly = n_rows a sqrt(3)/2 (n_rows even so the lattice is periodic)
  jitter           each coordinate moved by U(-jitter, jitter) * a
"""
from __future__ import annotations

import numpy as np


def hex_scene(n_side: int, d50: float = 4e-3, overlap: float = 0.01, seed: int = 0, *,
              n_rows: int | None = None, polydispersity: float = 0.04, jitter: float = 1e-3):
    """Jittered periodic hexagonal packing of ``n_side * n_rows`` polydisperse discs.

    Parameters
    ----------
    n_side : discs per row (x direction).
    d50 : nominal median diameter (m).
    overlap : mean overlap of lattice neighbours as a fraction of d50 (0.01 = 1 %).
    seed : seed of the numpy Generator for radii and jitter.
    n_rows : number of rows (y direction); must be even for a periodic lattice.
        Default: ``n_side`` rounded up to even.
    polydispersity : full relative width of the uniform radius distribution (0.04 = +-2 %).
        Keep it <= 2 * overlap + a few % so that contacts stay small.
    jitter : positional noise amplitude as a fraction of the lattice spacing.

    Returns
    -------
    positions : (N, 2) float64, Cartesian (m), inside [0, Lx) x [0, Ly).
    radii : (N,) float64 (m).
    cell : (2, 2) float64, diag(Lx, Ly) (m).
    """
    if n_side < 2:
        raise ValueError("n_side must be >= 2")
    if n_rows is None:
        n_rows = n_side + (n_side % 2)
    if n_rows < 2 or n_rows % 2:
        raise ValueError(f"n_rows must be an even number >= 2 for a periodic hex lattice, got {n_rows}")
    if not 0.0 <= overlap < 0.1:
        raise ValueError("overlap should be a small fraction of d50 (0 <= overlap < 0.1)")
    if not 0.0 <= polydispersity < 0.5:
        raise ValueError("polydispersity must be in [0, 0.5)")
    rng = np.random.default_rng(seed)
    a = d50 * (1.0 - overlap)
    h = a * np.sqrt(3.0) / 2.0
    ix, iy = np.meshgrid(np.arange(n_side), np.arange(n_rows), indexing="xy")
    x = (ix + 0.5 * (iy % 2) + 0.25) * a
    y = (iy + 0.5) * h
    pos = np.column_stack([x.ravel(), y.ravel()]).astype(np.float64)
    n = pos.shape[0]
    radii = 0.5 * d50 * (1.0 + polydispersity * (rng.random(n) - 0.5))
    pos += jitter * a * rng.uniform(-1.0, 1.0, size=(n, 2))
    lx, ly = n_side * a, n_rows * h
    pos[:, 0] = np.mod(pos[:, 0], lx)
    pos[:, 1] = np.mod(pos[:, 1], ly)
    cell = np.diag([lx, ly]).astype(np.float64)
    return pos, radii, cell


def tile_scene(positions, radii, cell, nx: int, ny: int):
    """Periodic copies of a rectangular-cell scene, nx by ny (e.g. 4 x 4 turns 4000 discs into 64000).

    The tiled scene has the same contacts and overlaps as the original (it is the same periodic
    medium), so it is a fair way to time a larger system built from a consolidated packing.
    Returns positions (nx ny N, 2), radii (nx ny N,), cell diag(nx Lx, ny Ly).
    """
    H = np.asarray(cell, dtype=np.float64)
    if H[0, 1] != 0.0 or H[1, 0] != 0.0:
        raise ValueError("only rectangular cells can be tiled")
    lx, ly = H[0, 0], H[1, 1]
    p = np.mod(np.asarray(positions, dtype=np.float64), [lx, ly])
    r = np.asarray(radii, dtype=np.float64)
    shifts = np.array([(i * lx, j * ly) for j in range(ny) for i in range(nx)])
    pos = (p[None, :, :] + shifts[:, None, :]).reshape(-1, 2)
    return pos, np.tile(r, nx * ny), np.diag([nx * lx, ny * ly])
