"""Particle-size grading that honours all of the paper's size facts at once.

The paper states d in [0.5, 1.5] d50 and Cu = d60/d10 = 1.69.  A diameter distribution
uniform by number gives Cu = 1.83 by number and 1.66 by disc area (the mass of a 2D disc),
so neither reading is met exactly by a uniform law.  Our reading (stated in every artefact):

* d50 is the *number* median ("the median particle diameter");
* Cu is read from the *mass* grading curve, i.e. weighted by disc area (how a sieve curve
  is read), unless the config asks for ``number``.

The family: diameters d = d50 (d_min_ratio + (d_max_ratio - d_min_ratio) X) with
X ~ Beta(a, a).  For a symmetric range around 1 (0.5 .. 1.5) the number median is exactly
d50 for every a; a = 1 is the uniform law, a < 1 spreads the sizes (Cu rises), a > 1
narrows them.  The shape a is fitted by root finding so that Cu holds under the chosen
weighting.  Diameters are drawn as the N quantiles k/(N-1) of the fitted law (stratified,
so the sample's d_min, d_max and median are exact and its Cu sits on the target) and then
shuffled with the seed; positions carry the randomness of the packing.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import optimize, stats

#: Shape bounds searched by the fit: Beta(a, a) with a in this range.
_SHAPE_BOUNDS = (0.02, 200.0)


def grading_percentile(diameters: np.ndarray, percent: float, weighting: str) -> float:
    """Diameter below which ``percent`` % of the sample lies, by number or by disc area.

    diameters (N,) m; weighting "number" or "area" (disc area ~ mass of a 2D disc).
    Linear interpolation on the cumulative curve evaluated at each sorted diameter.
    """
    d = np.sort(np.asarray(diameters, dtype=np.float64))
    w = np.ones_like(d) if weighting == "number" else d * d
    cum = np.cumsum(w)
    # midpoint rule: each particle's weight is centred on its diameter, so the curve is symmetric
    frac = (cum - 0.5 * w) / cum[-1]
    return float(np.interp(percent / 100.0, frac, d))


def grading_summary(diameters: np.ndarray) -> dict[str, float]:
    """d10, d50, d60, Cu under number and area weighting, and d_min, d_max (all m or 1)."""
    out: dict[str, float] = {"d_min": float(np.min(diameters)), "d_max": float(np.max(diameters))}
    for weighting in ("number", "area"):
        d10, d50, d60 = (grading_percentile(diameters, p, weighting) for p in (10, 50, 60))
        out[f"d10_{weighting}"] = d10
        out[f"d50_{weighting}"] = d50
        out[f"d60_{weighting}"] = d60
        out[f"cu_{weighting}"] = d60 / d10
    return out


@dataclass(frozen=True)
class Grading:
    """A fitted Beta(a, a) grading on [d_min_ratio, d_max_ratio] * d50."""

    d50: float
    d_min_ratio: float
    d_max_ratio: float
    shape: float

    def quantile(self, q: np.ndarray) -> np.ndarray:
        """Diameters (m) at number fractions q in [0, 1]."""
        x = stats.beta.ppf(q, self.shape, self.shape)
        return self.d50 * (self.d_min_ratio + (self.d_max_ratio - self.d_min_ratio) * x)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """N diameters (m): the stratified quantiles k/(N-1), shuffled by ``rng``."""
        d = self.quantile(np.linspace(0.0, 1.0, n))
        return rng.permutation(d)


def _cu_of_shape(shape: float, d_min_ratio: float, d_max_ratio: float, weighting: str,
                 n_eval: int = 4001) -> float:
    g = Grading(1.0, d_min_ratio, d_max_ratio, shape)
    return grading_summary(g.quantile(np.linspace(0.0, 1.0, n_eval)))[f"cu_{weighting}"]


_SCAN = np.exp(np.linspace(np.log(_SHAPE_BOUNDS[0]), np.log(_SHAPE_BOUNDS[1]), 61))


@lru_cache(maxsize=64)
def _scan_cached(d_min_ratio: float, d_max_ratio: float, weighting: str) -> tuple[float, ...]:
    return tuple(_cu_of_shape(a, d_min_ratio, d_max_ratio, weighting, n_eval=1001) for a in _SCAN)


def _scan(d_min_ratio: float, d_max_ratio: float, weighting: str) -> np.ndarray:
    return np.array(_scan_cached(float(d_min_ratio), float(d_max_ratio), weighting))


def achievable_cu(d_min_ratio: float, d_max_ratio: float, weighting: str) -> tuple[float, float]:
    """Range of Cu that the Beta family can produce on this size range and weighting.

    Cu(a) is not monotonic for wide ranges under area weighting (two far-apart modes put
    almost all the area in the large one), so the range comes from a scan over a.
    """
    cu = _scan(d_min_ratio, d_max_ratio, weighting)
    return float(cu.min()), float(cu.max())


def fit_grading(d50: float, d_min_ratio: float, d_max_ratio: float, cu: float,
                weighting: str) -> Grading:
    """Fit the Beta shape so that Cu = d60/d10 under ``weighting``; raises ValueError if impossible.

    Of several solutions, the one with the shape nearest the uniform law (a = 1) is taken.
    """
    scan = _scan(d_min_ratio, d_max_ratio, weighting) - cu
    brackets = [k for k in range(len(_SCAN) - 1) if scan[k] == 0 or scan[k] * scan[k + 1] < 0]
    if not brackets:
        lo, hi = cu + scan.min(), cu + scan.max()
        raise ValueError(
            f"uniformity coefficient {cu} cannot be produced with sizes "
            f"{d_min_ratio}..{d_max_ratio} d50 ({weighting} weighting): valid range is "
            f"{lo:.3f} < Cu < {hi:.3f}")
    k = min(brackets, key=lambda k: abs(np.log(_SCAN[k]) + np.log(_SCAN[k + 1])))
    f = lambda loga: _cu_of_shape(float(np.exp(loga)), d_min_ratio, d_max_ratio, weighting) - cu  # noqa: E731
    loga = optimize.brentq(f, np.log(_SCAN[k]), np.log(_SCAN[k + 1]), xtol=1e-10)
    return Grading(d50, d_min_ratio, d_max_ratio, float(np.exp(loga)))
