"""Stage ``figures``: the periodic tiling of Fig. 5 and the files' bytes, on the smoke config's golden artefacts."""
from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr

from pipeline.config import load_config
from pipeline.graph import REPO_ROOT
from stages import figures

GOLDEN = REPO_ROOT / "tests" / "golden" / "smoke"


def _all_nine_images(cells, margin=None):
    """Every polygon at all nine images, image-major: the tiling without leaving anything out."""
    polys, H = cells.polygons(), cells.cell
    out, idx = [], []
    for a in (-1, 0, 1):
        for c in (-1, 0, 1):
            t = H @ np.array([a, c])
            out.extend(p + t for p in polys)
            idx.append(np.arange(len(polys)))
    return out, np.concatenate(idx)


@pytest.fixture(scope="module")
def smoke():
    cfg = load_config(REPO_ROOT / "configs" / "smoke.yaml")
    cfg = cfg.model_copy(update={"figures": cfg.figures.model_copy(update={"formats": ["png", "pdf"]})})
    data = {s: xr.load_dataset(GOLDEN / f"{s}.nc") for s in ("biaxial", "voidcells", "slip")}
    return cfg, data


class TestTiledPolygons:
    def test_keeps_the_copies_that_reach_the_box_and_no_other(self):
        H = np.array([[2.0, 0.0], [0.0, 1.0]])
        square = np.array([[0.0, 0.0], [0.2, 0.0], [0.2, 0.2], [0.0, 0.2]])
        polys = [square + [0.9, 0.4],    # inside: once
                 square + [1.9, 0.4],    # across the right edge: also one cell width to the left
                 square + [1.9, 0.9],    # across the top right corner: four copies
                 square + [-0.1, 0.4]]   # across the left edge
        cells = SimpleNamespace(polygons=lambda: polys, cell=H)
        out, idx = figures._tiled_polygons(cells, margin=0.0)
        got = sorted((int(k), tuple(np.round(p[0] - polys[k][0], 9))) for p, k in zip(out, idx))
        assert got == sorted([(0, (0.0, 0.0)),
                              (1, (0.0, 0.0)), (1, (-2.0, 0.0)),
                              (2, (0.0, 0.0)), (2, (-2.0, 0.0)), (2, (0.0, -1.0)), (2, (-2.0, -1.0)),
                              (3, (0.0, 0.0)), (3, (2.0, 0.0))])
        # drawn in the order of the full tiling (image-major), so overlapping copies are painted as before
        full_out, full_idx = _all_nine_images(cells)
        order = [next(q for q, (fp, fk) in enumerate(zip(full_out, full_idx)) if fk == k and np.array_equal(fp, p))
                 for p, k in zip(out, idx)]
        assert order == sorted(order)

    def test_a_margin_keeps_a_copy_that_only_nearly_reaches_the_box(self):
        H = np.eye(2)
        near = [np.array([[1.005, 0.4], [1.1, 0.4], [1.1, 0.5]])]  # 0.005 right of the box
        cells = SimpleNamespace(polygons=lambda: near, cell=H)
        assert len(figures._tiled_polygons(cells, margin=0.0)[0]) == 1  # only the copy one cell to the left
        assert len(figures._tiled_polygons(cells, margin=0.01)[0]) == 2


class TestFigure5:
    def test_the_picture_is_the_full_tilings_pixel_for_pixel(self, smoke, monkeypatch):
        cfg, d = smoke
        culled, lim = figures.figure5(cfg, d["biaxial"], d["voidcells"], d["slip"])
        monkeypatch.setattr(figures, "_tiled_polygons", _all_nine_images)
        full, lim_full = figures.figure5(cfg, d["biaxial"], d["voidcells"], d["slip"])
        assert lim == lim_full
        assert culled["fig5_slip_fields.png"] == full["fig5_slip_fields.png"]
        assert len(culled["fig5_slip_fields.pdf"]) < len(full["fig5_slip_fields.pdf"])


    def test_each_panel_shows_its_stage_and_sense_within_its_row_limit(self, smoke, monkeypatch):
        """Panel (row, column) colours the void cells of its stage's snapshot pair with that sense's slip (every
        face's value appears, at least at the central image, and no other), and its colour limit is the 98th
        percentile of |slip| over the row's two panels, as taken here from slip.nc."""
        cfg, d = smoke
        made = []

        class Recorder(figures.PolyCollection):
            def __init__(self, polys, **kw):
                made.append((len(polys), np.asarray(kw["array"]), kw["clim"]))
                super().__init__(polys, **kw)
        monkeypatch.setattr(figures, "PolyCollection", Recorder)
        _, lims = figures.figure5(cfg, d["biaxial"], d["voidcells"], d["slip"])
        slip, face0 = d["slip"], d["voidcells"].pair_face_offset.values
        assert len(made) == 6
        for row, p in enumerate(int(q) for q in slip.stage_pair.values):
            lo, hi = face0[p], face0[p + 1]
            both = np.concatenate([slip.phi_left.values[lo:hi], slip.phi_right.values[lo:hi]])
            lim = np.quantile(np.abs(both), 0.98)
            assert lims[row] == pytest.approx(lim, rel=1e-12)
            for col, sense in enumerate(("left", "right")):
                n, values, clim = made[2 * row + col]
                phi = slip[f"phi_{sense}"].values[lo:hi]
                assert n >= hi - lo and len(values) == n
                np.testing.assert_array_equal(np.unique(values), np.unique(phi))
                assert clim == pytest.approx((-lim, lim), rel=1e-12)


class TestCompute:
    def test_same_inputs_same_bytes_and_the_plotted_data(self, smoke):
        cfg, d = smoke
        a = figures.compute(cfg, d)
        b = figures.compute(cfg, d)
        assert sorted(a.files) == sorted(b.files) and len(a.files) == 8  # four figures, png and pdf
        for name in a.files:
            assert a.files[name] == b.files[name], name
        np.testing.assert_array_equal(a.dataset.stress_ratio.values, d["biaxial"].stress_ratio.values)
        np.testing.assert_array_equal(a.dataset.stage_strain.values, d["slip"].stage_strain.values)
