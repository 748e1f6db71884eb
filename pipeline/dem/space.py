"""Periodic deforming cell (2D), jax-md style small pure functions.

Conventions
-----------
* ``H`` (2, 2) m: columns are the cell vectors a1 = H[:, 0], a2 = H[:, 1].
* Cartesian x = H s with reduced coordinates s in [0, 1)^2.
* An integer image counter ``img`` (N, 2) makes the unwrapped position
  x_unwrapped = H (s + img) available at any time.
* A pair p-q carries an integer image shift S (2,) so that the branch vector
  b = x_q + H S - x_p = H (s_q + S - s_p) points from p to the image of q.
* The velocity gradient of the cell is L = Hdot H^-1; the affine relative velocity
  of a branch b is L b = Hdot (s_q + S - s_p).
"""
import numpy as np
from numba import njit


def to_reduced(x, H):
    """Cartesian positions x (N, 2) m -> reduced s (N, 2), C-contiguous (the kernels' layout): s = H^-1 x."""
    return np.ascontiguousarray(np.linalg.solve(H, np.asarray(x, dtype=np.float64).T).T)


def to_cartesian(s, H):
    """Reduced s (N, 2) -> Cartesian x (N, 2) m: x = H s."""
    return np.asarray(s, dtype=np.float64) @ np.asarray(H, dtype=np.float64).T


def wrap(s):
    """Wrap reduced coordinates into [0, 1).

    Returns (s_wrapped (N, 2) float, shift (N, 2) int64) with s = s_wrapped + shift.
    """
    s = np.asarray(s, dtype=np.float64)
    k = np.floor(s)
    sw = s - k
    # s - floor(s) can round up to exactly 1.0 for tiny negative s; fold it back
    over = sw >= 1.0
    sw[over] = 0.0
    k[over] += 1.0
    return sw, k.astype(np.int64)


def unwrapped(s, img, H):
    """Unwrapped Cartesian positions H (s + img), (N, 2) m."""
    return to_cartesian(np.asarray(s) + np.asarray(img), H)


def branch(s_p, s_q, shift, H):
    """Branch vectors b = H (s_q + S - s_p), shapes (..., 2) -> (..., 2) m."""
    d = np.asarray(s_q) + np.asarray(shift) - np.asarray(s_p)
    return d @ np.asarray(H).T


def image_shift(s_p, s_q):
    """Minimum-image integer shift S (in reduced space) for the pair p -> q, (..., 2) int."""
    d = np.asarray(s_q) - np.asarray(s_p)
    return -np.rint(d).astype(np.int64)


def face_heights(H):
    """Perpendicular distances between opposite faces, (2,) m.

    h[0] is the distance between the faces s0 = 0 and s0 = 1 (spanned by a2): |det H| / |a2|.
    """
    det = abs(H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0])
    return np.array([det / np.hypot(H[0, 1], H[1, 1]), det / np.hypot(H[0, 0], H[1, 0])])


def velocity_gradient(H, Hdot):
    """L = Hdot H^-1 (2, 2) 1/s."""
    return np.asarray(Hdot) @ np.linalg.inv(H)


@njit(cache=True)
def inv2(H):
    """Inverse of a 2x2 matrix as a new (2, 2) array (numba)."""
    det = H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]
    out = np.empty((2, 2))
    out[0, 0] = H[1, 1] / det
    out[0, 1] = -H[0, 1] / det
    out[1, 0] = -H[1, 0] / det
    out[1, 1] = H[0, 0] / det
    return out


@njit(cache=True)
def face_heights_nb(H):
    """numba twin of :func:`face_heights`; returns (h0, h1)."""
    det = abs(H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0])
    return det / np.sqrt(H[0, 1] ** 2 + H[1, 1] ** 2), det / np.sqrt(H[0, 0] ** 2 + H[1, 0] ** 2)


def spatial_order(positions, cell, bits=16):
    """Permutation that lists particles along a Morton (Z-order) curve of the cell, so that discs close
    in space are close in memory (faster force loops on large assemblies). positions (N, 2) m, cell (2, 2).
    Use it to renumber a scene before building a Simulation; the engine itself keeps the caller's order."""
    s, _ = wrap(to_reduced(np.asarray(positions, np.float64), np.asarray(cell, np.float64)))
    q = np.minimum((s * (1 << bits)).astype(np.uint64), np.uint64((1 << bits) - 1))
    code = np.zeros(len(q), np.uint64)
    for b in range(bits):
        one = np.uint64(1)
        code |= ((q[:, 0] >> np.uint64(b)) & one) << np.uint64(2 * b)
        code |= ((q[:, 1] >> np.uint64(b)) & one) << np.uint64(2 * b + 1)
    return np.argsort(code, kind="stable")
