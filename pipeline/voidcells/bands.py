"""Orientation of the dominant band structure of a void-cell field (spec section 6).

Method (fixed here, stated in the artefacts):

0. Clipping (``clip_quantile`` < 1): phi is clipped to +/- the ``clip_quantile`` quantile of |phi| (not if that is
   0), so that the angle is that of the band pattern and not that of the arrangement of the few most extreme cells:
   in the paper run, at softening, the left-slip angle is 67.5 deg unclipped, 46.1 with the 0.5 % most extreme
   cells clipped and 45.2 with 2 % (study_band_clipping).
1. Raster: the periodic cell is sampled on an n1 x n2 grid of fractional coordinates
   (pixel centres), n_i chosen so that pixels are about ``pixel`` mean cell sizes
   (``h = sqrt(det H / F)``) across; every pixel takes the value of the void cell whose
   centroid is nearest (periodic images included), i.e. the cells are approximated by
   the Voronoi regions of their centroids.  The area-weighted mean is subtracted.
2. Power spectrum: P(m) = |FFT2(raster)|^2 on integer wave numbers m, Cartesian wave
   vector k = 2 pi H^-T m (exact for any, also sheared, periodic cell).  Modes with
   wavelength 2 pi/|k| outside [lambda_min, lambda_max] are dropped
   (default lambda_min = 3 h: the cell-scale noise; lambda_max = infinity).
3. Each mode is given the band orientation theta = angle(k) + 90 deg (bands run
   perpendicular to their wave vector) in (-90, 90], degrees from the x axis,
   counter-clockwise positive ("/" bands are positive).
4. The angular power spectrum (1 deg bins, circular Gaussian smoothing of ``smooth_deg``)
   locates the peak.  Within +/- ``window_deg`` of it the modes' powers minus the median
   mode power (a white background estimate, clipped at 0) weight a doubled-angle
   circular mean: that is the angle.
5. Uncertainty: the standard error of that angle, added in quadrature to half the angular
   spacing of the wave-vector lattice at the peak's mean wave number (the resolution limit
   of a finite periodic cell).  The standard error treats the field as one realisation of
   a random field, whose mode powers scatter about their means like exponential variables,
   independently but for the pair m, -m of a real field (one of each pair is kept): a
   parametric bootstrap multiplies each mode's power by a Gamma(2, 1/2) variable (mean 1,
   variance 1/2: an observed power's square is twice its mean's on average), ``bootstrap``
   times, redoes steps 3 - 4 (peak, window and all) and takes the RMS deviation of the
   angles: 0.9 - 1.3 x their scatter over realisations of band fields 8 and 25 deg wide
   (four seeds of 25; tests/voidcells/test_bands.py).  The angular width of the peak is no
   uncertainty: it is about window / sqrt(3) for any field, noise included.
6. Significance (``null_samples`` > 0): the peak's contrast, the smoothed angular spectrum's
   maximum over its mean, against that of ``null_samples`` isotropic spectra with the same
   radial profile: each mode's power drawn as the profile's mean at its |k| (shell means
   over shells 2 pi / sqrt(det H) wide, interpolated in log) times an Exp(1) variable, as
   an isotropic Gaussian field's would scatter; p = (1 + number of draws with a contrast at
   least as high) / (null_samples + 1).  Spatial correlation alone does not make a band:
   isotropic fields correlated over a tenth of the cell get p <= 0.05 in 0 - 8 % of
   realisations (square and sheared cells, three seeds of 25).  Both use fixed seeds (and
   streams of their own), so the same field gets the same numbers.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["rasterize", "band_orientation"]


def _wrap180(theta_deg):
    """Wrap to (-90, 90]."""
    t = np.mod(np.asarray(theta_deg, float) + 90.0, 180.0) - 90.0
    return np.where(t == -90.0, 90.0, t)


def rasterize(centroid, values, cell, shape):
    """Nearest-centroid raster of ``values`` on a ``shape = (n1, n2)`` fractional grid.

    Pixel ``[a, b]`` is at fractional coordinates ((a + 1/2)/n1, (b + 1/2)/n2).
    """
    return np.asarray(values, float)[_raster_index(centroid, cell, shape)]


def _raster_index(centroid, cell, shape):
    """(n1, n2) int: the cell whose centroid is nearest each pixel of rasterize's grid."""
    H = np.asarray(cell, float)
    c = np.asarray(centroid, float)
    F = len(c)
    n1, n2 = shape
    frac = np.mod(c @ np.linalg.inv(H).T, 1.0)
    c = frac @ H.T
    imgs = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)], float) @ H.T
    pts = (c[None] + imgs[:, None]).reshape(-1, 2)
    s1 = (np.arange(n1) + 0.5) / n1
    s2 = (np.arange(n2) + 0.5) / n2
    S1, S2 = np.meshgrid(s1, s2, indexing="ij")
    grid = np.column_stack([S1.ravel(), S2.ravel()]) @ H.T
    _, idx = cKDTree(pts).query(grid)
    return (idx % F).reshape(n1, n2)


def band_orientation(cells, phi, cell=None, *, pixel: float = 0.5, lambda_min=None,
                     lambda_max=None, smooth_deg: float = 4.0, window_deg: float = 20.0,
                     angle_range=None, null_samples: int = 0, bootstrap: int = 200,
                     clip_quantile: float = 1.0, return_details: bool = False):
    """Orientation (deg, in (-90, 90]) of the dominant band structure of ``phi``.

    ``cells`` is a VoidCells (or anything with ``centroid`` and ``area``); ``phi`` (F,).
    ``angle_range=(lo, hi)`` restricts the peak search to band angles in [lo, hi]
    (e.g. (0, 90) for the "/" family).  ``clip_quantile`` in (0, 1]: phi clipped to +/- that quantile of |phi|
    first (1: not clipped).  Returns ``(angle, uncertainty)`` (the standard
    error and the lattice resolution in quadrature, deg) and, with ``return_details``, a
    third item: a dict with the raster, the angular spectrum, the peak wavelength, its
    width, the standard error, the resolution, the contrast and (with ``null_samples``)
    the significance ``p``.  See the module docstring for the method.
    """
    H = np.asarray(cells.cell if cell is None else cell, float)
    cen = np.asarray(cells.centroid, float)
    area = np.asarray(cells.area, float)
    p = np.asarray(phi, float)
    F = len(p)
    if len(cen) != F:
        raise ValueError("phi must have one value per void cell")
    if not 0 < clip_quantile <= 1:
        raise ValueError(f"clip_quantile must lie in (0, 1], got {clip_quantile}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"phi has {int(np.sum(~np.isfinite(p)))} non-finite values: no band angle")
    if F and clip_quantile < 1:
        limit = float(np.quantile(np.abs(p), clip_quantile))
        if limit > 0:  # most cells exactly 0: clipping would leave nothing but zeros
            p = np.clip(p, -limit, limit)
    if F == 0 or np.ptp(p) == 0:
        raise ValueError("phi is constant: no band structure")
    detH = abs(np.linalg.det(H))
    h = np.sqrt(detH / F)
    lmin = 3.0 * h if lambda_min is None else float(lambda_min)
    lmax = np.inf if lambda_max is None else float(lambda_max)
    n = [max(16, 2 * int(np.ceil(np.linalg.norm(H[:, i]) / (pixel * h) / 2))) for i in (0, 1)]
    img = p[_raster_index(cen, H, n)] - (area * p).sum() / area.sum()
    P = np.abs(np.fft.fft2(img)) ** 2
    m1 = np.fft.fftfreq(n[0]) * n[0]
    m2 = np.fft.fftfreq(n[1]) * n[1]
    M1, M2 = np.meshgrid(m1, m2, indexing="ij")
    Ginv = 2 * np.pi * np.linalg.inv(H).T
    kx = Ginv[0, 0] * M1 + Ginv[0, 1] * M2
    ky = Ginv[1, 0] * M1 + Ginv[1, 1] * M2
    kk = np.hypot(kx, ky)
    with np.errstate(divide="ignore"):
        lam = np.where(kk > 0, 2 * np.pi / kk, np.inf)
    sel = (kk > 0) & (lam >= lmin) & (lam <= lmax)
    # drop the Nyquist row/column (their sign of k is ambiguous)
    sel &= (np.abs(M1) < n[0] / 2) & (np.abs(M2) < n[1] / 2)
    # one of each pair m, -m: a real field's two have the same power and the same band angle
    sel &= (M1 > 0) | ((M1 == 0) & (M2 > 0))
    w = P[sel]
    th = _wrap180(np.rad2deg(np.arctan2(ky[sel], kx[sel])) + 90.0)
    kw = kk[sel]
    if w.sum() <= 0:
        raise ValueError("the field has no power in the selected wavelength range")
    est = _Estimator(th, kw, smooth_deg, window_deg, angle_range)
    ang, width, kmean, contrast, smooth = est(w)
    if ang is None:
        raise ValueError("the field has no power in the selected wavelength range")
    rng = np.random.default_rng([NULL_SEED, 0])
    # parametric bootstrap, the whole estimate redone: each mode's power times a Gamma(2, 1/2) variable (mean 1,
    # variance 1/2), since an observed power w of mean S has E[w^2] = 2 S^2, so w^2 / 2 is S^2 on average
    boot = [est(w * rng.gamma(2.0, 0.5, size=w.size))[0] for _ in range(int(bootstrap))]
    boot = np.array([b for b in boot if b is not None])
    se = float(np.sqrt(np.mean(_wrap180(boot - ang) ** 2))) if boot.size else float("nan")
    dk = 2 * np.pi / np.sqrt(detH)
    res = float(np.rad2deg(dk / kmean)) / 2.0
    unc = float(np.hypot(se, res))
    if return_details:
        details = {
            "raster": img,
            "angles_deg": est.centers,
            "angular_spectrum": smooth,
            "peak_wavelength": 2 * np.pi / kmean,
            "peak_width_deg": width,
            "standard_error_deg": se,
            "resolution_deg": res,
            "contrast": contrast,
            "grid_shape": tuple(n),
        }
        if null_samples > 0:
            details["p"] = _isotropic_p(w, kw, dk, est, contrast, int(null_samples),
                                        np.random.default_rng([NULL_SEED, 1]))
        return ang, unc, details
    return ang, unc


class _Estimator:
    """Steps 3 - 4 of the module docstring for mode powers w (one per mode pair, at band angles th, deg, and wave
    numbers kw, 1/m): (angle, peak width, mean wave number, contrast, smoothed angular spectrum); angle None if
    no power is left to weigh."""

    def __init__(self, th, kw, smooth_deg, window_deg, angle_range):
        self.th, self.kw, self.window = th, kw, window_deg
        self.centers = np.arange(-89.5, 90.0, 1.0)  # 1 deg bins over (-90, 90]
        self.bins = np.clip(np.floor(th + 90.0).astype(int), 0, 179)
        d = np.arange(-90, 90)
        ker = np.exp(-0.5 * (d / smooth_deg) ** 2)
        self.ker_hat = np.fft.fft(np.roll(ker / ker.sum(), -90))
        self.searched = np.ones(180, bool)
        if angle_range is not None:
            lo, hi = angle_range
            self.searched = (self.centers >= lo) & (self.centers <= hi)
        self.two = np.deg2rad(2 * th)

    def spectrum(self, w):
        """(smoothed angular spectrum (180,), its contrast: maximum where searched over the mean)."""
        hist = np.bincount(self.bins, weights=w, minlength=180)[:180]
        sm = np.real(np.fft.ifft(np.fft.fft(hist) * self.ker_hat))
        return sm, float(np.max(sm[self.searched]) / np.mean(sm))

    def __call__(self, w):
        smooth, contrast = self.spectrum(w)
        peak = self.centers[int(np.argmax(np.where(self.searched, smooth, -np.inf)))]
        inwin = np.abs(_wrap180(self.th - peak)) <= self.window
        ww = np.clip(w - np.median(w), 0.0, None) * inwin  # less a white background
        if ww.sum() <= 0:
            ww = w * inwin
        if ww.sum() <= 0:
            return None, np.nan, np.nan, contrast, smooth
        ang = float(_wrap180(0.5 * np.rad2deg(np.arctan2((ww * np.sin(self.two)).sum(),
                                                          (ww * np.cos(self.two)).sum()))))
        dd = _wrap180(self.th - ang)
        width = float(np.sqrt((ww * dd ** 2).sum() / ww.sum()))
        return ang, width, float((ww * self.kw).sum() / ww.sum()), contrast, smooth


#: the seed of the bootstrap and of the isotropic draws (fixed: the same field gets the same numbers)
NULL_SEED = 20240611


def _radial_profile(w, kw, dk):
    """(modes,) the mean power an isotropic spectrum would give each mode: the shell means of w over shells of wave
    number dk wide, interpolated in log against the shells' mean wave numbers at each mode's own |k| (the power may
    change several times across one shell)."""
    shell = np.floor(kw / dk).astype(np.int64)
    count = np.bincount(shell)
    full = count > 0
    mean_w = np.bincount(shell, weights=w)[full] / count[full]
    mean_k = np.bincount(shell, weights=kw)[full] / count[full]
    return np.exp(np.interp(kw, mean_k, np.log(np.maximum(mean_w, np.finfo(float).tiny))))


def _isotropic_p(w, kw, dk, est, contrast, samples, rng):
    """p of the contrast against ``samples`` isotropic spectra: each mode's power drawn as the radial profile's
    mean at its |k| (_radial_profile) times an Exp(1) variable (module docstring, step 6)."""
    mean = _radial_profile(w, kw, dk)
    higher = 0
    for _ in range(samples):
        higher += est.spectrum(mean * rng.exponential(size=w.size))[1] >= contrast
    return (1 + higher) / (samples + 1)
