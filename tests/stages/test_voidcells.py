"""On every snapshot the smoke run saved: the void-cell invariants and the sum rule hold to round-off."""
import numpy as np
import xarray as xr

from stages.voidcells import load_pair_cells


def open_stage(root, name):
    with xr.open_dataset(root / "smoke" / f"{name}.nc") as ds:
        return ds.load()


class TestInvariantsOnSmokeRun:
    def test_euler_and_area_sum(self, smoke_results):
        vc = open_stage(smoke_results[0], "voidcells")
        assert vc.sizes["pair"] >= 3
        assert np.all(vc.euler.values == 0)
        assert np.all(vc.area_sum_rel_error.values < 1e-12)
        assert np.all(vc.min_area.values > 0)
        # 1/<n> + 1/<l> = 1/2 with the valence l (distinct discs per cell, from the stored cells): exact in the
        # pairs whose cells meet no disc twice, above 1/2 in the others
        size = np.diff(vc.face_vertex_offset.values)
        face0 = vc.pair_face_offset.values
        for p in range(vc.sizes["pair"]):
            f = slice(face0[p], face0[p + 1])
            cut = int(np.count_nonzero(size[f] > vc.face_valence.values[f]))
            assert vc.n_cut_vertex_faces.values[p] == cut
            resid = 1 / vc.mean_coordination.values[p] + 1 / vc.face_valence.values[f].mean() - 0.5
            assert abs(resid) < 1e-12 if cut == 0 else resid > 0

    def test_stored_cells_rebuild_exactly(self, smoke_results):
        root = smoke_results[0]
        vc, b = open_stage(root, "voidcells"), open_stage(root, "biaxial")
        cells = load_pair_cells(vc, b, 0)
        x = cells.unwrapped_vertices()
        polys = np.split(x, cells.offsets[1:-1])
        area = [0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]) for p in polys]
        assert np.allclose(area, cells.area, rtol=1e-12, atol=0)

    def test_sum_rule_on_every_pair(self, smoke_results):
        slip = open_stage(smoke_results[0], "slip")
        assert np.all(slip.sum_rule_residual.values < 1e-10)
        # axis 2 compressed: both modes have a positive area-weighted mean
        assert np.all(slip.mean_left.values > 0) and np.all(slip.mean_right.values > 0)
