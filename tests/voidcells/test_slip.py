"""Tests of pipeline.voidcells.slip: modes, the normalised slip field, statistics."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.voidcells import (LEFT, MODE_INDEX, RIGHT, SLIP_LABELS, extract_void_cells,
                                slip_field, slip_modes, slip_statistics, velocity_gradients)

from ._packings import random_packing


def simple_shear(theta_deg, gamma=1.0):
    """L = gamma t (x) n: slip on planes along t = (cos, sin)(theta), n = t rotated -90."""
    t = np.array([np.cos(np.deg2rad(theta_deg)), np.sin(np.deg2rad(theta_deg))])
    n = np.array([t[1], -t[0]])
    return gamma * np.outer(t, n)


class TestSlipModes:
    def test_unit_norm_and_orthogonal_at_45(self):
        p, m = slip_modes(45.0)
        assert np.isclose((p * p).sum(), 1) and np.isclose((m * m).sum(), 1)
        assert abs((p * m).sum()) < 1e-15
        np.testing.assert_allclose(p, 0.5 * np.array([[1, -1], [1, -1]]))
        np.testing.assert_allclose(m, 0.5 * np.array([[1, 1], [-1, -1]]))

    @settings(max_examples=30, deadline=None)
    @given(beta=st.floats(1, 89))
    def test_unit_norm_traceless_any_beta(self, beta):
        for P in slip_modes(beta):
            assert np.isclose((P * P).sum(), 1)
            assert abs(np.trace(P)) < 1e-15

    def test_expanded_form(self):
        rng = np.random.default_rng(0)
        L = rng.standard_normal((2, 2))
        b = np.deg2rad(30)
        c, s = np.cos(b), np.sin(b)
        p, m = slip_modes(30)
        assert np.isclose((L * p).sum(), c * s * (L[0, 0] - L[1, 1]) - c * c * L[0, 1] + s * s * L[1, 0])
        assert np.isclose((L * m).sum(), c * s * (L[0, 0] - L[1, 1]) + c * c * L[0, 1] - s * s * L[1, 0])

    def test_left_right_from_the_sense_of_slip(self):
        """Phi(+) is sinistral (counter-clockwise spin) shear on +beta planes = LEFT."""
        p, m = slip_modes(45)
        np.testing.assert_allclose(p, simple_shear(45))
        spin = lambda A: 0.5 * (A[1, 0] - A[0, 1])  # noqa: E731
        assert spin(p) > 0 and spin(m) < 0
        assert (LEFT, RIGHT) == ("plus", "minus")
        assert SLIP_LABELS == {"left": "plus", "right": "minus"}
        assert MODE_INDEX[LEFT] == 0 and MODE_INDEX[RIGHT] == 1
        # Phi(-): slip direction (cos, -sin) beta on planes at -beta, normal (sin, cos)
        t, n = np.array([1, -1]) / np.sqrt(2), np.array([1, 1]) / np.sqrt(2)
        np.testing.assert_allclose(m, np.outer(t, n))


class TestSlipField:
    @pytest.mark.parametrize("gamma", [1e-3, -2e-3])
    def test_simple_shear_on_one_plane_registers_in_its_own_mode(self, gamma):
        Dn = 1e-3
        Lc = np.diag([Dn, 0.0])  # |Dbar| = Dn
        for theta, own in ((45, 0), (-45, 1)):
            Lf = simple_shear(theta, gamma)[None]
            phis = slip_field(Lf, Lc)
            # full magnitude in its own mode (the sign is the sense of slip) ...
            assert np.isclose(abs(phis[own][0]), abs(gamma) / Dn)
            assert np.isclose(phis[own][0], (1 if theta > 0 else -1) * gamma / Dn)
            # ... and nothing in the other
            assert abs(phis[1 - own][0]) < 1e-12 * abs(gamma / Dn)

    def test_biaxial_compression_gives_positive_mean_in_both_modes(self):
        x, r, H, ci, cj, cs = random_packing(150, 0)
        c = extract_void_cells(x, r, H, ci, cj, cs)
        rng = np.random.default_rng(2)
        dH = H @ np.diag([4e-4, -1e-3])  # axis 2 compressed, axis 1 expands
        Lc = dH @ np.linalg.inv(H)
        du = x @ Lc.T + 2e-4 * rng.standard_normal(x.shape)
        Lb = velocity_gradients(c, x, H, du, dH)
        pp, pm = slip_field(Lb, Lc)
        D = 0.5 * (Lc + Lc.T)
        expect = 0.5 * (Lc[0, 0] - Lc[1, 1]) / np.sqrt((D * D).sum())
        for phi in (pp, pm):
            assert np.isclose((c.area * phi).sum() / c.area.sum(), expect, rtol=1e-10)
            assert expect > 0

    def test_normalisation_is_frobenius_of_sym_part(self):
        Lc = np.array([[3.0, 4.0], [-4.0, 0.0]])  # sym = diag(3, 0): |D| = 3
        L = np.array([[[1.0, 0.0], [0.0, -1.0]]])
        pp, pm = slip_field(L, Lc)
        assert np.isclose(pp[0], 1.0 / 3) and np.isclose(pm[0], 1.0 / 3)

    def test_zero_cell_deformation_raises(self):
        with pytest.raises(ValueError):
            slip_field(np.zeros((1, 2, 2)), np.array([[0.0, 1.0], [-1.0, 0.0]]))


class TestSlipStatistics:
    def test_hand_made(self):
        phi = np.array([2.0, -1.0, 0.5, 0.0, 4.0, -3.0, 1.0, 1.0, 1.0, 1.0, 1.0])
        area = np.array([1.0, 2.0, 1.0, 1.0, 0.5, 1.0, 1.0, 1.0, 1.0, 1.0, 1.5])
        s = slip_statistics(phi, area)
        A = area.sum()  # 12
        assert np.isclose(s["mean"], (area * phi).sum() / A)
        assert np.isclose(s["negative_area_fraction"], 3.0 / 12)
        # ceil(0.1 * 11) = 2 cells with the largest |phi|: 4.0 (A 0.5) and -3.0 (A 1)
        tot = (area * np.abs(phi)).sum()
        assert np.isclose(s["top_share"], (0.5 * 4 + 1 * 3) / tot)
        assert np.isclose(s["top_area_fraction"], 1.5 / 12)
        assert s["n_cells"] == 11
        assert np.isclose(s["std"], np.sqrt((area * (phi - s["mean"]) ** 2).sum() / A))

    def test_uniform_field(self):
        s = slip_statistics(np.ones(20), np.ones(20))
        assert s["mean"] == 1 and s["std"] == 0 and s["negative_area_fraction"] == 0
        assert np.isclose(s["top_share"], 0.1) and np.isclose(s["top_area_fraction"], 0.1)

    @settings(max_examples=30, deadline=None)
    @given(st.lists(st.tuples(st.floats(-5, 5), st.floats(0.1, 3)), min_size=1, max_size=60))
    def test_bounds(self, rows):
        phi, area = np.array(rows).T
        s = slip_statistics(phi, area)
        assert 0 <= s["negative_area_fraction"] <= 1
        if np.any(phi != 0):
            assert s["top_area_fraction"] - 1e-12 <= 1
            assert 0 <= s["top_share"] <= 1 + 1e-12

    def test_a_subnormal_field_still_has_its_shares(self):
        """A |phi| underflows to 0 for phi = 5e-324 (found by test_bounds): the shares are those of any scaled field."""
        s = slip_statistics([5e-324, 0.0, 5e-324], [0.5, 1.0, 1.5])
        assert s["top_share"] == pytest.approx(0.25) and s["top_area_fraction"] == pytest.approx(1 / 6)

    def test_bad_input(self):
        with pytest.raises(ValueError):
            slip_statistics([1.0], [1.0, 2.0])
        with pytest.raises(ValueError):
            slip_statistics([1.0], [1.0], top_fraction=0)
