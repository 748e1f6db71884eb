"""Stage ``figures``: the paper's Figures 3, 4 and 5, plus band angle and negative slip against strain.

Writes PNG/PDF files under ``results/<config>/figures/`` and one dataset with the data
plotted, so a figure can be checked (and diffed) without reading pixels.
"""
from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

from pipeline.artefacts import var  # noqa: E402
from pipeline.config import PipelineConfig  # noqa: E402
from pipeline.graph import StageOutput  # noqa: E402
from stages.voidcells import load_pair_cells  # noqa: E402

STAGE_COLOURS = ("tab:green", "tab:red", "tab:purple")


def _save(fig, cfg: PipelineConfig, stem: str) -> dict[str, bytes]:
    out = {}
    for fmt in cfg.figures.formats:
        buf = io.BytesIO()
        # no dates or software versions in the files: same data, same bytes
        meta = {"CreationDate": None} if fmt == "pdf" else {"Software": None}
        fig.savefig(buf, format=fmt, dpi=cfg.figures.dpi, metadata=meta)
        out[f"{stem}.{fmt}"] = buf.getvalue()
    plt.close(fig)
    return out


def _mark_stages(ax, slip: xr.Dataset, x, y, b: xr.Dataset) -> None:
    """The stages (a) - (c) on the curve y(x), and the biaxial run b's critical-state window."""
    for k, label in enumerate(slip.stage.values):
        e = float(slip.stage_strain.values[k])
        ax.plot([100 * e], [np.interp(e, x, y)], "o", color=STAGE_COLOURS[k], ms=7,
                label=f"({'abc'[k]}) {label}, eps22 = {100 * e:.2f} %")
    # a window that holds the peak is seldom a critical state (a short run, as the smoke config's): say what it is
    window = "critical state (averaged)" if b.attrs["critical_state_after_peak"] else "averaged window (holds the peak)"
    ax.axvspan(100 * float(b.attrs["critical_state_from_strain"]), 100 * x[-1], color="0.9", zorder=0, label=window)


def figure3(cfg, b, slip) -> dict[str, bytes]:
    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    eps, r = b.axial_strain.values, b.stress_ratio.values
    ax.plot(100 * eps, r, "k-", lw=1.2)
    _mark_stages(ax, slip, eps, r, b)
    ax.set_xlabel(r"axial strain $\varepsilon_{22}$ (%)")
    ax.set_ylabel(r"stress ratio $\sigma_{22}/\sigma_{11}$ (-)")
    ax.set_title(f"Fig. 3: stress ratio, {b.sizes['particle']} discs")
    ax.legend(fontsize=7, loc="lower right")
    return _save(fig, cfg, "fig3_stress_ratio")


def figure4(cfg, b, slip) -> dict[str, bytes]:
    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    eps, e = b.axial_strain.values, b.void_ratio.values
    ax.plot(100 * eps, e, "k-", lw=1.2)
    _mark_stages(ax, slip, eps, e, b)
    ax.set_xlabel(r"axial strain $\varepsilon_{22}$ (%)")
    ax.set_ylabel("void ratio e (-)")
    ax.set_title("Fig. 4: void ratio")
    ax.legend(fontsize=7, loc="lower right")
    return _save(fig, cfg, "fig4_void_ratio")


#: fraction of the drawn box's width and height by which a polygon's bounding box may miss the box and still be drawn
#: (far more than a polygon's edge line reaches: 0.1 pt)
TILE_MARGIN = 0.01


def _tiled_polygons(cells, margin: float = TILE_MARGIN) -> tuple[list[np.ndarray], np.ndarray]:
    """Polygons (vertices (k, 2), m) and their face index, at the cell's image and its 8 neighbouring images, so
    that the drawn box [0, H_00] x [0, H_11] is tiled; a copy whose bounding box lies outside the box (widened by
    ``margin``) is left out: the axes would clip all of it away, and the PDF of Fig. 5 took 18.6 s to write
    with all nine copies of every polygon (one to three copies reach the box). Image-major order, as drawn."""
    polys = cells.polygons()
    H = cells.cell
    lo = np.array([p.min(axis=0) for p in polys]).reshape(-1, 2)
    hi = np.array([p.max(axis=0) for p in polys]).reshape(-1, 2)
    box = np.array([H[0, 0], H[1, 1]])
    pad = margin * box
    out, idx = [], []
    for a in (-1, 0, 1):
        for c in (-1, 0, 1):
            t = H @ np.array([a, c])
            reach = np.all((hi + t >= -pad) & (lo + t <= box + pad), axis=1)
            keep = np.flatnonzero(reach)
            out.extend(polys[k] + t for k in keep)
            idx.append(keep)
    return out, np.concatenate(idx)


def figure5(cfg, b, vc, slip) -> dict[str, bytes]:
    fig, axes = plt.subplots(3, 2, figsize=(8, 11.5), layout="constrained")
    face0 = vc.pair_face_offset.values
    pairs = [int(p) for p in slip.stage_pair.values]
    fields = {s: slip[f"phi_{s}"].values for s in ("left", "right")}
    # one symmetric colour limit per row (stage): slip grows ~10 x from initial loading to the peak, so one
    # limit for all would leave row (a) pale; each row's colour bar states its limit
    lims = [float(np.quantile(np.abs(np.concatenate([fields[s][face0[p]: face0[p + 1]] for s in fields])), 0.98))
            or 1.0 for p in pairs]
    cmap = plt.get_cmap("RdBu")  # red negative, blue positive, as in the paper
    for row, p in enumerate(pairs):
        lim = lims[row]
        cells = load_pair_cells(vc, b, p)
        polys, idx = _tiled_polygons(cells)
        H = cells.cell
        for col, sense in enumerate(("left", "right")):
            ax = axes[row, col]
            phi = fields[sense][face0[p]: face0[p + 1]]
            pc = PolyCollection(polys, array=phi[idx], cmap=cmap, clim=(-lim, lim), edgecolors="face", linewidths=0.1)
            ax.add_collection(pc)
            ax.set_xlim(0, H[0, 0])
            ax.set_ylim(0, H[1, 1])
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ang = float(slip[f"band_angle_{sense}"].values[p])
            unc = float(slip[f"band_angle_uncertainty_{sense}"].values[p])
            pv = float(slip[f"band_significance_p_{sense}"].values[p])
            band = f"band {ang:.0f} +- {unc:.0f} deg" + ("" if np.isnan(pv) else f" (p {pv:.2g})")
            ax.set_title(f"({'abc'[row]}) {slip.stage.values[row]}, {sense} slip\n"
                         f"eps22 = {100 * slip.stage_strain.values[row]:.2f} %, {band}", fontsize=8)
        fig.colorbar(pc, ax=axes[row, :], orientation="vertical", shrink=0.8, extend="both",
                     label=f"slip, row ({'abc'[row]}): |limit| {lim:.3g}")
    fig.suptitle("Fig. 5: left and right slip in the void cells\n"
                 r"left: $\Phi^{\beta+}$, sinistral on the $+\beta$ planes; right: $\Phi^{\beta-}$, dextral on the "
                 r"$-\beta$ planes (blue: with the mean gradient, red: against it)", fontsize=9)
    return _save(fig, cfg, "fig5_slip_fields"), lims


def figure_bands(cfg, slip) -> dict[str, bytes]:
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6, 6), sharex=True, layout="constrained")
    eps = 100 * slip.pair_axial_strain.values
    for sense, m in (("left", "o-"), ("right", "s-")):
        a1.errorbar(eps, slip[f"band_angle_{sense}"].values, yerr=slip[f"band_angle_uncertainty_{sense}"].values,
                    fmt=m, ms=3, capsize=2, label=f"{sense} slip")
        a2.plot(eps, slip[f"negative_area_fraction_{sense}"].values, m, ms=3, label=f"{sense} slip")
    a1.set_ylabel("band angle from x (deg)")
    a2.set_ylabel("area fraction with negative slip (-)")
    a2.set_xlabel(r"axial strain $\varepsilon_{22}$ (%)")
    a1.legend(fontsize=8)
    return _save(fig, cfg, "fig_bands_vs_strain")


def compute(cfg: PipelineConfig, inputs: dict) -> StageOutput:
    b, vc, slip = inputs["biaxial"], inputs["voidcells"], inputs["slip"]
    files = {**figure3(cfg, b, slip), **figure4(cfg, b, slip)}
    f5, lim = figure5(cfg, b, vc, slip)
    files.update(f5)
    files.update(figure_bands(cfg, slip))
    ds = xr.Dataset({
        "axial_strain": var(("record",), b.axial_strain.values, "1", "eps22 (Figs. 3, 4)"),
        "stress_ratio": var(("record",), b.stress_ratio.values, "1", "sigma22/sigma11 (Fig. 3)"),
        "void_ratio": var(("record",), b.void_ratio.values, "1", "void ratio (Fig. 4)"),
        "stage_strain": var(("stage",), slip.stage_strain.values, "1", "eps22 of the Fig. 5 panels"),
        "colour_limit": var(("stage",), lim, "1", "symmetric colour limit of each Fig. 5 row (98th percentile "
                                                  "of |phi| of its two panels)"),
    })
    ds.attrs["files"] = ", ".join(sorted(files))
    metrics = {"files": len(files), **{f"fig5_colour_limit_{'abc'[k]}": x for k, x in enumerate(lim)}}
    return StageOutput(ds, metrics, files=files)
