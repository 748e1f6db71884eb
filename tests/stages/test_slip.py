"""The rule that picks (a) initial loading, (b) peak, (c) softening from the stress-ratio curve."""
import numpy as np
import pytest
import xarray as xr

from pipeline.config import build_config
from stages.slip import choose_pairs, stage_strains


def curve():
    eps = np.linspace(0, 0.2, 2001)
    # rises to 2.4 at 2 %, softens to a critical 1.8
    r = np.where(eps < 0.02, 1 + 1.4 * np.sin(np.pi / 2 * eps / 0.02), 1.8 + 0.6 * np.exp(-(eps - 0.02) / 0.02))
    ds = xr.Dataset({"axial_strain": ("record", eps), "stress_ratio": ("record", r)})
    ds.attrs["critical_state_from_strain"] = 0.12
    return ds, eps, r


class TestStageStrains:
    def test_rules(self):
        ds, eps, r = curve()
        a, b, c = stage_strains(build_config({"name": "t"}), ds)
        assert b == pytest.approx(0.02, abs=1e-4)
        # (a): sin(pi/2 x) = 0.4 -> x = 2/pi asin(0.4)
        assert a == pytest.approx(0.02 * 2 / np.pi * np.arcsin(0.4), abs=2e-4)
        # (c): 2.4 - 0.5 * (2.4 - 1.8) = 2.1 reached at 0.02 + 0.02 ln 2
        assert c == pytest.approx(0.02 + 0.02 * np.log(2), abs=2e-4)

    def test_explicit_strains_win(self):
        ds, _, _ = curve()
        cfg = build_config({"name": "t", "slip": {"strains": [0.001, 0.02, 0.05]}})
        assert stage_strains(cfg, ds) == [0.001, 0.02, 0.05]


class TestPeriodicOriginInvariance:
    """Moving the periodic origin re-wraps discs and changes every image shift, but not the physics:
    each void cell keeps its velocity gradient (this catches a wrong image term in the increments)."""

    def test_cell_gradients_do_not_depend_on_the_origin(self, smoke_results):
        from pipeline.voidcells import extract_void_cells, velocity_gradients
        from stages.slip import displacement_increment
        b = xr.load_dataset(smoke_results[0] / "smoke" / "biaxial.nc")
        pair = b.sizes["pair"] - 1
        k1, k2 = int(b.pair_first[pair]), int(b.pair_second[pair])
        h1, h2 = b.snapshot_cell.values[k1], b.snapshot_cell.values[k2]
        lo, hi = b.pair_contact_offset.values[pair: pair + 2]
        ci, cj, cs = b.contact_i.values[lo:hi], b.contact_j.values[lo:hi], b.contact_shift.values[lo:hi]

        def gradients(origin):
            def rewrap(k):
                t = b.snapshot_reduced.values[k] + origin
                fl = np.floor(t)
                return t - fl, b.snapshot_images.values[k] + fl.astype(np.int64), fl.astype(np.int64)
            s1, n1, fl1 = rewrap(k1)
            s2, n2, _ = rewrap(k2)
            x1 = s1 @ h1.T
            cells = extract_void_cells(x1, b.radius.values, h1, ci, cj, cs + fl1[cj] - fl1[ci])
            lbar = velocity_gradients(cells, x1, h1, displacement_increment(s1, n1, s2, n2, h1, h2), h2 - h1)
            keys = [frozenset(cells.vertices[cells.offsets[f]:cells.offsets[f + 1]]) for f in range(cells.n_faces)]
            return dict(zip(keys, lbar))

        a, c = gradients(np.zeros(2)), gradients(np.array([0.5, 0.37]))
        assert set(a) == set(c)
        scale = max(np.abs(v).max() for v in a.values())
        assert max(np.abs(a[k] - c[k]).max() for k in a) < 1e-9 * scale


class TestLeftAndRight:
    def test_left_slip_is_the_plus_mode_of_the_design_on_every_pair(self, smoke_results):
        """phi_left / phi_right in slip.nc against Lbar : Phi(beta, +/-) / |Dbar| written out from the design's
        matrices (void-cells.md section 4), |Dbar| from the biaxial artefact's own cells: the stage's left is
        the plus mode, its right the minus mode (the sense of each is tests/voidcells/test_slip.py's)."""
        root = smoke_results[0] / "smoke"
        b, vc, sl = (xr.load_dataset(root / f"{n}.nc") for n in ("biaxial", "voidcells", "slip"))
        c = s = np.sqrt(0.5)  # beta = 45 deg
        plus = np.array([[c * s, -c * c], [s * s, -c * s]])
        minus = np.array([[c * s, c * c], [-s * s, -c * s]])
        off = vc.pair_face_offset.values
        for p in range(sl.sizes["pair"]):
            h1, h2 = (b.snapshot_cell.values[int(b[k].values[p])] for k in ("pair_first", "pair_second"))
            lcell = (h2 - h1) @ np.linalg.inv(h1)
            dnorm = np.linalg.norm(0.5 * (lcell + lcell.T))
            lbar = sl.face_lbar.values[off[p]: off[p + 1]]
            for name, mode in (("phi_left", plus), ("phi_right", minus)):
                expected = np.einsum("fij,ij->f", lbar, mode) / dnorm
                np.testing.assert_allclose(sl[name].values[off[p]: off[p + 1]], expected, rtol=1e-12,
                                           atol=1e-12 * np.abs(expected).max(), err_msg=f"{name}, pair {p}")


class TestReferenceAngles:
    def test_mohr_coulomb_and_roscoe_from_analytic_curves(self):
        from stages.slip import reference_angles
        eps = np.linspace(0, 0.1, 1001)
        r = 3.0 - 50 * (eps - 0.03) ** 2          # peak R = 3 at 3 %: sin(phi) = 1/2, phi = 30 deg
        ev = -(2 / 3) * eps                        # D = 2/3: sin(psi) = D / (2 + D) = 1/4
        ds = xr.Dataset({"axial_strain": ("record", eps), "stress_ratio": ("record", r),
                         "volumetric_strain": ("record", ev)})
        a = reference_angles(ds)
        assert a["friction_angle_peak_deg"] == pytest.approx(30.0, abs=1e-6)
        assert a["mohr_coulomb_angle_deg"] == pytest.approx(60.0, abs=1e-6)
        assert a["dilatancy_angle_peak_deg"] == pytest.approx(np.degrees(np.arcsin(0.25)), abs=1e-6)
        assert a["dilatancy_rate_peak"] == pytest.approx(2 / 3, abs=1e-9)
        assert a["roscoe_angle_deg"] == pytest.approx(45 + np.degrees(np.arcsin(0.25)) / 2, abs=1e-6)


class TestDilatancyRate:
    def test_windowed_slope_recovers_a_piecewise_linear_volume_change(self):
        from stages.biaxial import dilatancy_rate
        eps = np.linspace(0, 0.1, 401)
        ev = np.where(eps < 0.02, 0.5 * eps, 0.01 - 0.4 * (eps - 0.02))  # contraction, then dilation at 0.4
        rng = np.random.default_rng(0)
        d = dilatancy_rate(eps, ev + 1e-6 * rng.standard_normal(eps.size))
        assert d[eps > 0.04].max() == pytest.approx(0.4, abs=2e-3)
        assert d[eps < 0.01] == pytest.approx(-0.5, abs=2e-3)


class TestChoosePairs:
    def test_the_nearest_pairs_when_they_are_in_order(self):
        eps = np.arange(0, 0.2, 0.005)
        chosen, problems = choose_pairs(eps, [0.0074, 0.0349, 0.061])
        assert chosen == [1, 7, 12] and problems == []

    def test_a_later_stage_never_takes_an_earlier_pair(self):
        # (b) and (c) both nearest the pair at 0.05: (c) takes the next one, 0.055
        eps = np.arange(0, 0.2, 0.005)
        chosen, problems = choose_pairs(eps, [0.01, 0.0501, 0.0502])
        assert chosen == [2, 10, 11] and problems == []

    def test_a_run_too_short_for_softening_says_so(self):
        eps = np.arange(0, 0.051, 0.01)  # pairs up to 0.05; peak 0.0549 and softening 0.0578 beyond them
        chosen, problems = choose_pairs(eps, [0.0137, 0.0549, 0.0578])
        assert chosen == [1, 5, 5]
        assert len(problems) == 1 and "(c) softening" in problems[0] and "final_axial_strain" in problems[0]

    def test_a_pair_far_from_its_target_says_so(self):
        eps = np.array([0.0, 0.01, 0.02, 0.03])
        chosen, problems = choose_pairs(eps, [0.0, 0.01, 0.2])
        assert chosen == [0, 1, 3]
        assert len(problems) == 1 and "(c) softening" in problems[0] and "0.17" in problems[0]


def test_explicit_strains_must_come_in_loading_order():
    from pipeline.config import ConfigError
    with pytest.raises(ValueError, match=r"must be in loading order"):
        build_config({"name": "t", "slip": {"strains": [0.05, 0.03, 0.01]}})
    assert build_config({"name": "t", "slip": {"strains": [0.01, 0.03, 0.05]}}).slip.strains == [0.01, 0.03, 0.05]
    assert issubclass(ConfigError, ValueError)
