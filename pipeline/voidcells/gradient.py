"""Displacement-gradient increment of every void cell (spec section 3).

For a face with counter-clockwise unwrapped vertices X_1..X_m and vertex displacement
increments V_1..V_m (cyclic), with J(a) = (a_2, -a_1):

    A    = 1/2 sum_k X_k x X_{k+1}
    Lbar = (1/A) sum_k 1/2 (V_k + V_{k+1}) (outer) J(X_{k+1} - X_k)

i.e. Lbar_ij = (1/A) closed-integral of u_i n_j ds with u linear along each edge.
A vertex reached through the boundary with accumulated shift S_k moves by du_k + dH S_k.
"""
from __future__ import annotations

import numpy as np

__all__ = ["velocity_gradients", "cell_velocity_gradient"]


def cell_velocity_gradient(cell, cell_increment):
    """Lbar_cell = dH H^-1 of the periodic cell itself."""
    H = np.asarray(cell, float)
    return np.asarray(cell_increment, float) @ np.linalg.inv(H)


def velocity_gradients(cells, positions, cell, displacement, cell_increment):
    """(F,2,2) displacement-gradient increment ``Lbar_f[i, j] = d du_i / d x_j``.

    Parameters
    ----------
    cells : VoidCells of the first snapshot (its topology and shifts are used).
    positions : (N,2) positions of the first snapshot (the geometry X of the formula).
    cell : (2,2) H1 of the first snapshot.
    displacement : (N,2) total Cartesian displacement of every particle between the two
        snapshots (affine part included, boundary crossings unwrapped).
    cell_increment : (2,2) dH = H2 - H1.

    Divide the result by the time or the strain increment outside, consistently with
    ``Lbar_cell = dH H1^-1``.  Only centre translations enter (no spins).
    """
    x = np.asarray(positions, float)
    H = np.asarray(cell, float)
    du = np.asarray(displacement, float)
    dH = np.asarray(cell_increment, float)
    if du.shape != x.shape:
        raise ValueError("displacement must have the shape of positions")
    off = np.asarray(cells.offsets)
    v = np.asarray(cells.vertices)
    S = np.asarray(cells.vertex_shifts, float)
    M = len(v)
    F = len(off) - 1
    if F == 0:
        return np.zeros((0, 2, 2))
    first = off[:-1]
    fid = np.repeat(np.arange(F), np.diff(off))
    X = x[v] + S @ H.T
    X = X - X[first][fid]  # relative to the first vertex: better round-off
    U = du[v] + S @ dH.T
    nxt = np.arange(M) + 1
    nxt[off[1:] - 1] = first
    dX = X[nxt] - X
    J = np.column_stack([dX[:, 1], -dX[:, 0]])
    Um = 0.5 * (U + U[nxt])
    contrib = Um[:, :, None] * J[:, None, :]
    total = np.add.reduceat(contrib, first, axis=0)
    area = 0.5 * np.add.reduceat(X[:, 0] * X[nxt, 1] - X[:, 1] * X[nxt, 0], first)
    return total / area[:, None, None]
