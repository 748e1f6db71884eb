"""Slip modes, the normalised slip field and its statistics (spec section 4, paper Eq. 4.1).

    Phi(beta, +) = [[ c s, -c^2 ], [ +s^2, -c s ]]  = t_+ (outer) n_+,
                   t_+ = ( cos b,  sin b), n_+ = (sin b, -cos b)
    Phi(beta, -) = [[ c s, +c^2 ], [ -s^2, -c s ]]  = t_- (outer) n_-,
                   t_- = ( cos b, -sin b), n_- = (sin b,  cos b)

so Phi(+) is a simple shear u = gamma t_+ (n_+ . x) on planes inclined at +beta to the
x axis, and Phi(-) one on planes at -beta.  The spin of Phi(+) is counter-clockwise
(W_21 = +1/2): seen from either side of the +beta plane the other side moves to the left,
i.e. sinistral = LEFT slip.  Phi(-) has a clockwise spin: dextral = RIGHT slip on the
-beta plane.  Hence ``LEFT = "plus"`` and ``RIGHT = "minus"``.
"""
from __future__ import annotations

import numpy as np

__all__ = ["slip_modes", "slip_field", "slip_statistics", "LEFT", "RIGHT", "SLIP_SENSE",
           "NORMALISATION", "TOP_FRACTION"]

LEFT = "plus"
RIGHT = "minus"
#: mode name -> (sense of slip, plane inclination sign)
SLIP_SENSE = {
    "plus": "left (sinistral, counter-clockwise spin) slip on planes at +beta",
    "minus": "right (dextral, clockwise spin) slip on planes at -beta",
}
NORMALISATION = ("phi_i = Lbar_i : Phi(beta, +/-) / |Dbar|, Dbar = sym(dH H1^-1), "
                 "|Dbar| = sqrt(Dbar : Dbar) (Frobenius)")
TOP_FRACTION = 0.1


def slip_modes(beta_deg: float = 45.0):
    """The two unit mode tensors ``(Phi_plus, Phi_minus)`` at angle ``beta``."""
    b = np.deg2rad(beta_deg)
    c, s = np.cos(b), np.sin(b)
    plus = np.array([[c * s, -c * c], [s * s, -c * s]])
    minus = np.array([[c * s, c * c], [-s * s, -c * s]])
    return plus, minus


def slip_field(Lbar, Lbar_cell, beta_deg: float = 45.0):
    """``(phi_plus, phi_minus)`` (F,) = ``Lbar_f : Phi / |sym(Lbar_cell)|``.

    ``Lbar`` (F,2,2) and ``Lbar_cell`` (2,2) must be over the same increment (both
    displacement-gradient increments, or both rates): the ratio is dimensionless.
    """
    L = np.asarray(Lbar, float)
    Lc = np.asarray(Lbar_cell, float)
    D = 0.5 * (Lc + Lc.T)
    nD = float(np.sqrt((D * D).sum()))
    if not nD > 0:
        raise ValueError("|Dbar| = 0: the cell did not deform over the increment")
    plus, minus = slip_modes(beta_deg)
    return (np.einsum("fij,ij->f", L, plus) / nD, np.einsum("fij,ij->f", L, minus) / nD)


def slip_statistics(phi, area, top_fraction: float = TOP_FRACTION):
    """Area-weighted statistics of a slip field.

    Returns a dict:
      mean                   sum A phi / sum A
      std                    area-weighted standard deviation
      negative_area_fraction sum of A over cells with phi < 0 / sum A
      top_fraction           the fraction used (default 0.1)
      top_share              share of total slip carried by the top cells:
                             the n_top = ceil(top_fraction * F) cells with the largest
                             |phi| (ties by index), sum_top A|phi| / sum_all A|phi|
      top_area_fraction      area of those cells / total area (the share a uniform field
                             would give; top_share / top_area_fraction is a
                             concentration factor)
      n_cells                F
    """
    p = np.asarray(phi, float).ravel()
    a = np.asarray(area, float).ravel()
    if p.shape != a.shape or p.size == 0:
        raise ValueError("phi and area must be non-empty and of equal length")
    if not 0 < top_fraction <= 1:
        raise ValueError("top_fraction must be in (0, 1]")
    A = a.sum()
    mean = float((a * p).sum() / A)
    std = float(np.sqrt((a * (p - mean) ** 2).sum() / A))
    neg = float(a[p < 0].sum() / A)
    n_top = int(np.ceil(top_fraction * p.size - 1e-9))
    order = np.lexsort((np.arange(p.size), -np.abs(p)))[:n_top]
    mag = np.abs(p)
    big = mag.max()
    if 0 < big < np.inf:  # |phi| scaled by a power of two into [0.5, 1): exact, and A |phi| cannot underflow
        mag = np.ldexp(mag, -int(np.frexp(big)[1]))
    w = a * mag
    tot = w.sum()
    share = float(w[order].sum() / tot) if tot > 0 else float("nan")
    return {
        "mean": mean,
        "std": std,
        "negative_area_fraction": neg,
        "top_fraction": float(top_fraction),
        "top_share": share,
        "top_area_fraction": float(a[order].sum() / A),
        "n_cells": int(p.size),
    }
