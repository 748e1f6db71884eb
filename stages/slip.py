"""Stage ``slip``: void-cell velocity gradients and the left/right slip fields (paper Eq. 4.1).

For every snapshot pair: Lbar of each void cell of the first snapshot from the displacement
increment over the pair (vertices through the boundary move with du + dH S), the cell's
gradient dH H1^-1, and phi = Lbar_f : Phi(beta, +/-) / |sym(dH H1^-1)|.  The three loading
stages are then picked from the stress-ratio curve:
(b) peak = the pair nearest the maximum stress ratio;
(a) initial loading = the pair nearest the first strain where (R - 1) reaches
    ``initial_loading_fraction`` of its peak value (R = sigma22/sigma11);
(c) softening = the pair nearest the first strain after the peak where R has dropped
    ``softening_fraction`` of the way from the peak to the critical-state mean;
unless ``slip.strains`` names the three strains.  Each stage takes its pair among those after the
previous stage's (:func:`choose_pairs`), and a run too short for a stage says so.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline.artefacts import var
from pipeline.config import PipelineConfig
from pipeline.graph import StageError, StageOutput
from pipeline.voidcells import (CONVENTIONS, LEFT, RIGHT, band_orientation, slip_field, slip_statistics,
                               velocity_gradients)
from stages.voidcells import load_pair_cells

STAGE_LABELS = ("initial loading", "peak", "softening")
MODES = {"left": LEFT, "right": RIGHT}  # slip sense -> "plus"/"minus" mode of slip_field


def stage_strains(cfg: PipelineConfig, biaxial: xr.Dataset) -> list[float]:
    """Target eps22 of (a), (b), (c) from the stress-ratio curve (rules in the module docstring)."""
    if cfg.slip.strains is not None:
        return list(cfg.slip.strains)
    eps, r = biaxial.axial_strain.values, biaxial.stress_ratio.values
    i_peak = int(np.argmax(r))
    q = r - 1.0
    reach = np.nonzero(q[: i_peak + 1] >= cfg.slip.initial_loading_fraction * q[i_peak])[0]
    eps_a = float(eps[reach[0]]) if reach.size else float(eps[i_peak] / 2)
    cs = eps >= float(biaxial.attrs["critical_state_from_strain"])
    r_cs = float(np.mean(r[cs])) if cs.any() else float(r[-1])
    level = r[i_peak] - cfg.slip.softening_fraction * (r[i_peak] - r_cs)
    after = np.nonzero((np.arange(r.size) > i_peak) & (r <= level))[0]
    eps_c = float(eps[after[0]]) if after.size else float(eps[-1])
    return [eps_a, float(eps[i_peak]), eps_c]


def choose_pairs(pair_eps, targets) -> tuple[list[int], list[str]]:
    """The pair of each stage (a), (b), (c): the one nearest its target strain among the pairs after the
    previous stage's, so the three come in loading order and differ; and what is wrong with the choice (a
    stage with no later pair left takes the previous stage's, a run too short for it; a pair farther from
    its target than the pairs' spacing). pair_eps (P,) ascending; targets (3,)."""
    pair_eps = np.asarray(pair_eps, float)
    if pair_eps.size == 0:
        raise StageError("[slip] the biaxial run has no snapshot pair: lower biaxial.snapshot_every_strain or raise "
                         "biaxial.final_axial_strain")
    spacing = float(np.max(np.diff(pair_eps))) if pair_eps.size > 1 else np.inf
    chosen, problems = [], []
    for s, t in enumerate(targets):
        later = np.arange(pair_eps.size) if not chosen else np.arange(chosen[-1] + 1, pair_eps.size)
        if later.size == 0:
            chosen.append(chosen[-1])
            problems.append(f"stage ({'abc'[s]}) {STAGE_LABELS[s]}: no snapshot pair after eps22 = "
                            f"{pair_eps[chosen[-1]]:.4g} for its target {t:.4g}, so it shows the same pair as "
                            f"({'abc'[s - 1]}); raise biaxial.final_axial_strain")
            continue
        p = int(later[np.argmin(np.abs(pair_eps[later] - t))])
        chosen.append(p)
        if abs(pair_eps[p] - t) > spacing:
            problems.append(f"stage ({'abc'[s]}) {STAGE_LABELS[s]}: the pair at eps22 = {pair_eps[p]:.4g} is "
                            f"{abs(pair_eps[p] - t):.3g} from its target {t:.4g}, more than the pairs' spacing "
                            f"{spacing:.3g}")
    return chosen, problems


def reference_angles(biaxial: xr.Dataset, window: float = 0.01) -> dict:
    """Mohr-Coulomb and Roscoe band angles from the x axis (deg), from the macroscopic curves.

    phi_peak: sin(phi) = (R - 1)/(R + 1) at the peak stress ratio R = sigma22/sigma11.
    psi: sin(psi) = -d eps_v / (d eps22 - d eps11) = D / (2 + D), D = -d eps_v / d eps22 the
    dilatancy rate, fitted by least squares over ``window`` of axial strain centred on the peak.
    The band itself (not its normal) lies at 45 - angle/2 from the major (vertical) axis, so from x:
    theta_MC = 45 + phi/2, theta_Roscoe = 45 + psi/2.
    """
    eps, r, ev = biaxial.axial_strain.values, biaxial.stress_ratio.values, biaxial.volumetric_strain.values
    i = int(np.argmax(r))
    sel = np.abs(eps - eps[i]) <= window / 2
    slope = np.polyfit(eps[sel], ev[sel], 1)[0] if sel.sum() >= 3 else float("nan")
    d = -slope
    phi = np.degrees(np.arcsin((r[i] - 1) / (r[i] + 1)))
    psi = np.degrees(np.arcsin(np.clip(d / (2 + d), -1, 1)))
    return {"friction_angle_peak_deg": float(phi), "dilatancy_angle_peak_deg": float(psi),
            "dilatancy_rate_peak": float(d), "mohr_coulomb_angle_deg": float(45 + phi / 2),
            "roscoe_angle_deg": float(45 + psi / 2)}


def displacement_increment(reduced1, images1, reduced2, images2, h1, h2) -> np.ndarray:
    """(N,2) displacement over the pair of each disc's *wrapped* position x1 = H1 s1.

    The same periodic image at the second snapshot is H2 (s2 + images2 - images1), so
    du = H2 (s2 + n2 - n1) - H1 s1.  (The unwrapped displacement H2 (s2 + n2) - H1 (s1 + n1)
    differs by dH n1 and would corrupt every cell with a disc that has crossed the boundary.)
    """
    return (reduced2 + images2 - images1) @ h2.T - reduced1 @ h1.T


def pair_slip(cfg: PipelineConfig, voidcells: xr.Dataset, biaxial: xr.Dataset, pair: int) -> dict:
    cells = load_pair_cells(voidcells, biaxial, pair)
    k1, k2 = int(biaxial.pair_first.values[pair]), int(biaxial.pair_second.values[pair])
    h1, h2 = biaxial.snapshot_cell.values[k1], biaxial.snapshot_cell.values[k2]
    du = displacement_increment(biaxial.snapshot_reduced.values[k1], biaxial.snapshot_images.values[k1],
                                biaxial.snapshot_reduced.values[k2], biaxial.snapshot_images.values[k2], h1, h2)
    dh = h2 - h1
    lbar = velocity_gradients(cells, cells.positions, h1, du, dh)
    lbar_cell = dh @ np.linalg.inv(h1)
    phi = dict(zip(("plus", "minus"), slip_field(lbar, lbar_cell, cfg.slip.beta_deg)))
    det = abs(np.linalg.det(h1))
    resid = np.abs(np.einsum("f,fij->ij", cells.area, lbar) - det * lbar_cell).max() / (det * np.abs(lbar_cell).max())
    out = {"cells": cells, "lbar": lbar, "sum_rule_residual": float(resid)}
    for sense, mode in MODES.items():
        st = slip_statistics(phi[mode], cells.area)
        angle, unc, d = band_orientation(cells, phi[mode], h1, pixel=cfg.slip.band_pixel,
                                         null_samples=cfg.slip.band_null_samples,
                                         clip_quantile=cfg.slip.band_clip_quantile, return_details=True)
        out[sense] = {"phi": phi[mode], "stats": st, "angle": float(angle), "angle_unc": float(unc),
                      "angle_p": float(d.get("p", np.nan)), "contrast": float(d["contrast"])}
    return out


def compute(cfg: PipelineConfig, inputs: dict) -> StageOutput:
    b, vc = inputs["biaxial"], inputs["voidcells"]
    pair_eps = vc.pair_axial_strain.values
    results = [pair_slip(cfg, vc, b, p) for p in range(vc.sizes["pair"])]
    targets = stage_strains(cfg, b)
    chosen, problems = choose_pairs(pair_eps, targets)

    v: dict[str, xr.Variable] = {
        "pair_axial_strain": var(("pair",), pair_eps, "1", "eps22 of the pair's first snapshot"),
        "sum_rule_residual": var(("pair",), [r["sum_rule_residual"] for r in results], "1",
                                 "max |sum_f A_f Lbar_f - det H Lbar_cell| / (det H max |Lbar_cell|)"),
        "stage_target_strain": var(("stage",), targets, "1", "eps22 the rule asks for"),
        "stage_pair": var(("stage",), chosen, "1", "pair nearest the target after the previous stage's"),
        "stage_strain": var(("stage",), pair_eps[chosen], "1", "eps22 of the chosen pair"),
        "face_lbar": var(("face", "row", "col"), np.concatenate([r["lbar"] for r in results]), "1",
                         "void-cell displacement gradient increment over the pair, Lbar[i, j] = d du_i / d x_j "
                         "(extension positive, unlike the conventions attribute's stress and strain)"),
    }
    for sense in MODES:
        v[f"phi_{sense}"] = var(("face",), np.concatenate([r[sense]["phi"] for r in results]), "1",
                                f"{sense} slip phi = Lbar : Phi(beta, {'+' if MODES[sense] == 'plus' else '-'}) "
                                f"/ |Dbar| (Eq. 4.1)")
        v[f"band_angle_{sense}"] = var(("pair",), [r[sense]["angle"] for r in results], "degree",
                                       f"orientation of the dominant band of {sense} slip, from the x axis "
                                       f"(phi clipped to +/- its {cfg.slip.band_clip_quantile:g} quantile of |phi|)")
        v[f"band_angle_uncertainty_{sense}"] = var(("pair",), [r[sense]["angle_unc"] for r in results], "degree",
                                                   "standard error of the band angle (+) the wave-vector "
                                                   "lattice's resolution")
        v[f"band_contrast_{sense}"] = var(("pair",), [r[sense]["contrast"] for r in results], "1",
                                          "angular spectrum's maximum over its mean")
        v[f"band_significance_p_{sense}"] = var(("pair",), [r[sense]["angle_p"] for r in results], "1",
                                                "p of the peak contrast against isotropic spectra of the same "
                                                "radial profile (nan: slip.band_null_samples = 0)")
        for key, units in (("mean", "1"), ("negative_area_fraction", "1"), ("top_share", "1")):
            v[f"{key}_{sense}"] = var(("pair",), [r[sense]["stats"][key] for r in results], units,
                                      f"{key.replace('_', ' ')} of {sense} slip (area-weighted)")
    ds = xr.Dataset(v, coords={"stage": var(("stage",), list(STAGE_LABELS), None, "loading stage")})
    ds.attrs.update({"title": "slip fields in the void cells", "beta_deg": cfg.slip.beta_deg,
                     "normalisation": "|Dbar| = Frobenius norm of sym(dH H1^-1) over the same increment",
                     "left_mode": LEFT, "right_mode": RIGHT,
                     "pair_rule": "snapshot pairs on a regular strain grid; each stage takes the nearest pair "
                                  "after the previous stage's",
                     **{f"convention_{k}": CONVENTIONS[k] for k in
                        ("slip_left", "slip_right", "gradient", "top_share", "negative_area_fraction",
                         "band_orientation")}})
    metrics = {"sum_rule_residual_max": float(ds.sum_rule_residual.max()), **reference_angles(b),
               "stage_pairs_distinct": len(set(chosen)) == len(chosen), "stage_pair_warnings": len(problems)}
    for s_i, label in enumerate(("a_initial_loading", "b_peak", "c_softening")):
        p = chosen[s_i]
        metrics[f"{label}_strain"] = float(pair_eps[p])
        metrics[f"{label}_distance_from_target"] = float(abs(pair_eps[p] - targets[s_i]))
        for sense in MODES:
            r = results[p][sense]
            metrics[f"{label}_{sense}_band_angle_deg"] = r["angle"]
            metrics[f"{label}_{sense}_band_angle_unc_deg"] = r["angle_unc"]
            metrics[f"{label}_{sense}_band_p"] = r["angle_p"]  # NaN without a test: null in the metrics file
            metrics[f"{label}_{sense}_mean"] = r["stats"]["mean"]
            metrics[f"{label}_{sense}_negative_area_fraction"] = r["stats"]["negative_area_fraction"]
            metrics[f"{label}_{sense}_top10_share"] = r["stats"]["top_share"]
    return StageOutput(ds, metrics, warnings=list(problems))
