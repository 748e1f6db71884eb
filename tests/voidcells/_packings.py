"""Test packings built from scratch: lattices and random dense polydisperse packings.

Contacts are the pairs with overlap > 0, found by brute force with the minimum image
(the shortest of the 9 images around the rounded fractional separation).
"""
from __future__ import annotations

import functools

import numpy as np
from scipy.spatial import cKDTree

_OFFS = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)])


def min_image_pairs(positions, cell, i=None, j=None):
    """(i, j, S, dist) for the given (default: all i<j) pairs, S the minimum-image shift."""
    x = np.asarray(positions, float)
    H = np.asarray(cell, float)
    if i is None:
        i, j = np.triu_indices(len(x), 1)
    Hinv = np.linalg.inv(H)
    d = (x[j] - x[i]) @ Hinv.T
    base = -np.round(d)
    cand = base[:, None, :] + _OFFS[None]  # (P,9,2)
    vec = (d[:, None, :] + cand) @ H.T
    dist = np.sqrt((vec ** 2).sum(-1))
    k = np.argmin(dist, axis=1)
    S = cand[np.arange(len(i)), k].astype(np.int64)
    return i, j, S, dist[np.arange(len(i)), k]


def contacts(positions, radii, cell):
    """Pairs with overlap > 0 (min image), as (i, j, S)."""
    r = np.asarray(radii, float)
    i, j, S, dist = min_image_pairs(positions, cell)
    m = dist < r[i] + r[j]
    return i[m], j[m], S[m]


def square_lattice(n1, n2, a=1.0, b=None, radius_factor=0.51):
    b = a if b is None else b
    I, J = np.meshgrid(np.arange(n1), np.arange(n2), indexing="ij")
    x = np.column_stack([(I.ravel() + 0.5) * a, (J.ravel() + 0.5) * b])
    H = np.diag([n1 * a, n2 * b]).astype(float)
    r = np.full(len(x), radius_factor * max(a, b))
    return x, r, H


def hex_lattice(n1, n2, a=1.0, radius_factor=0.51):
    assert n2 % 2 == 0
    h = a * np.sqrt(3) / 2
    I, J = np.meshgrid(np.arange(n1), np.arange(n2), indexing="ij")
    I, J = I.ravel(), J.ravel()
    x = np.column_stack([(I + 0.5 * (J % 2) + 0.25) * a, (J + 0.5) * h])
    H = np.diag([n1 * a, n2 * h])
    r = np.full(len(x), radius_factor * a)
    return x, r, H


def wrap(positions, cell):
    H = np.asarray(cell, float)
    f = np.mod(np.asarray(positions) @ np.linalg.inv(H).T, 1.0)
    return f @ H.T


@functools.lru_cache(maxsize=64)
def _random_packing(n, seed, phi, shear, iters):
    rng = np.random.default_rng(seed)
    r = 0.5 * rng.uniform(0.5, 1.5, n)
    L = np.sqrt(np.pi * (r ** 2).sum() / phi)
    H = np.array([[L, shear * L], [0.0, L]])
    x = rng.random((n, 2)) @ H.T
    pi = pj = None
    for it in range(iters):
        if it % 10 == 0:
            i, j, S, dist = min_image_pairs(x, H)
            m = dist < r[i] + r[j] + 0.6
            pi, pj = i[m], j[m]
        i, j, S, dist = min_image_pairs(x, H, pi, pj)
        ov = r[i] + r[j] - dist
        m = ov > 0
        if not m.any():
            break
        vec = (x[j[m]] + S[m] @ H.T - x[i[m]]) / dist[m, None]
        f = 0.5 * ov[m, None] * vec
        dx = np.zeros_like(x)
        np.add.at(dx, i[m], -f)
        np.add.at(dx, j[m], f)
        x = wrap(x + 0.5 * dx, H)
    ci, cj, cs = contacts(x, r, H)
    return x, r, H, ci, cj, cs


def random_packing(n=150, seed=0, phi=0.86, shear=0.0, iters=150):
    """Dense random polydisperse packing (radii 0.25..0.75) relaxed by overlap removal
    above jamming, so the discs overlap slightly; returns copies of
    (positions, radii, H, ci, cj, cs)."""
    return tuple(np.array(a, copy=True) for a in _random_packing(n, seed, phi, shear, iters))


@functools.lru_cache(maxsize=8)
def _kdtree_packing(n, seed, phi, iters, scale):
    rng = np.random.default_rng(seed)
    r = 0.5 * scale * rng.uniform(0.5, 1.5, n)
    L = np.sqrt(np.pi * (r ** 2).sum() / phi)
    x = rng.random((n, 2)) * L
    for _ in range(iters):
        p = cKDTree(x, boxsize=L).query_pairs(2 * r.max(), output_type="ndarray")
        d = x[p[:, 1]] - x[p[:, 0]]
        d -= L * np.round(d / L)
        dist = np.linalg.norm(d, axis=1)
        ov = r[p[:, 0]] + r[p[:, 1]] - dist
        m = ov > 0
        f = 0.5 * ov[m, None] * d[m] / dist[m, None]
        dx = np.zeros_like(x)
        np.add.at(dx, p[m, 0], -f)
        np.add.at(dx, p[m, 1], f)
        x = np.mod(x + 0.5 * dx, L)
    p = cKDTree(x, boxsize=L).query_pairs(2 * r.max(), output_type="ndarray")
    d = x[p[:, 1]] - x[p[:, 0]]
    S = -np.round(d / L).astype(np.int64)
    dist = np.linalg.norm(d + L * S, axis=1)
    m = dist < r[p[:, 0]] + r[p[:, 1]]
    return x, r, np.diag([L, L]), p[m, 0], p[m, 1], S[m]


def large_packing(n=1000, seed=1, phi=0.86, iters=150, scale=1.0):
    """Dense random packing in a square cell built with a periodic k-d tree (fast for
    thousands of discs); same return layout as :func:`random_packing`."""
    return tuple(np.array(a, copy=True) for a in _kdtree_packing(n, seed, phi, iters, scale))
