"""Tests of pipeline.voidcells.bands: band orientation of synthetic striped fields."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.voidcells import band_orientation, extract_void_cells, rasterize

from ._packings import contacts, large_packing, square_lattice, wrap


def _cells(sheared=False):
    x, r, H, ci, cj, cs = large_packing(1000, seed=2)
    if sheared:  # the same periodic packing described by a sheared cell
        H = np.array([[H[0, 0], H[0, 0]], [0.0, H[1, 1]]])
        x = wrap(x, H)
        ci, cj, cs = contacts(x, r, H)
    return extract_void_cells(x, r, H, ci, cj, cs)


@pytest.fixture(scope="module")
def cells():
    return _cells()


def stripes(c, theta_deg, wavelength, amp=1.0, square=False):
    n = np.array([-np.sin(np.deg2rad(theta_deg)), np.cos(np.deg2rad(theta_deg))])
    v = np.cos(2 * np.pi * (c.centroid @ n) / wavelength)
    return amp * (np.sign(v) if square else v)


def angdiff(a, b):
    return abs((a - b + 90) % 180 - 90)


class TestBandOrientation:
    @pytest.mark.parametrize("theta", [30.0, -50.0])
    @pytest.mark.parametrize("noise", [0.0, 1.0])
    def test_recovers_striped_field(self, cells, theta, noise):
        rng = np.random.default_rng(int(theta) + 100)
        L = np.sqrt(np.linalg.det(cells.cell))
        phi = stripes(cells, theta, L / 5) + noise * rng.standard_normal(cells.n_faces)
        ang, unc = band_orientation(cells, phi)
        assert -90 < ang <= 90
        assert angdiff(ang, theta) <= unc
        assert unc < 15

    def test_square_wave_stripes(self, cells):
        L = np.sqrt(np.linalg.det(cells.cell))
        ang, unc = band_orientation(cells, stripes(cells, 30.0, L / 4, square=True))
        assert angdiff(ang, 30.0) <= unc

    def test_dominant_of_two_families_and_angle_range(self, cells):
        L = np.sqrt(np.linalg.det(cells.cell))
        phi = stripes(cells, 30.0, L / 5) + 0.5 * stripes(cells, -50.0, L / 4)
        ang, unc = band_orientation(cells, phi)
        assert angdiff(ang, 30.0) <= unc
        ang2, unc2 = band_orientation(cells, phi, angle_range=(-90, 0))
        assert angdiff(ang2, -50.0) <= unc2

    def test_sheared_cell_description(self):
        c = _cells(sheared=True)
        L = c.cell[1, 1]
        for theta in (30.0, -50.0):
            ang, unc = band_orientation(c, stripes(c, theta, L / 5))
            assert angdiff(ang, theta) <= unc

    def test_details(self, cells):
        L = np.sqrt(np.linalg.det(cells.cell))
        ang, unc, d = band_orientation(cells, stripes(cells, 30.0, L / 5), return_details=True)
        assert np.isclose(d["peak_wavelength"], L / 5, rtol=0.15)
        assert d["angles_deg"][np.argmax(d["angular_spectrum"])] == pytest.approx(ang, abs=3)
        assert np.isclose(unc, np.hypot(d["standard_error_deg"], d["resolution_deg"]))
        assert d["standard_error_deg"] < d["peak_width_deg"]  # a peak's location is known better than its width

    @settings(max_examples=8, deadline=None)
    @given(theta=st.floats(-89.0, 90.0))
    def test_any_angle(self, cells, theta):
        L = np.sqrt(np.linalg.det(cells.cell))
        ang, unc = band_orientation(cells, stripes(cells, theta, L / 6))
        assert angdiff(ang, theta) <= unc < 10  # and an uncertainty that says something

    def test_constant_field_raises(self, cells):
        with pytest.raises(ValueError):
            band_orientation(cells, np.ones(cells.n_faces))


class TestClipping:
    """1 % of the cells, on a line at -40 deg, far out (30 against stripes of amplitude 1 at 30 deg): they set the
    raw field's angle; clipped to its 98th or 99th percentile of |phi| the stripes' angle comes back."""

    @staticmethod
    def _stripes_and_a_line_of_extremes(c):
        L = np.sqrt(np.linalg.det(c.cell))
        phi = stripes(c, 30.0, L / 5) + 0.5 * np.random.default_rng(8).standard_normal(c.n_faces)
        t = np.deg2rad(-40.0)
        centred = np.mod(c.centroid @ np.linalg.inv(c.cell).T, 1.0) @ c.cell.T - c.cell.sum(axis=1) / 2
        line = np.argsort(np.abs(centred @ np.array([-np.sin(t), np.cos(t)])))[: c.n_faces // 100]
        with_line = phi.copy()
        with_line[line] = 30.0
        return phi, with_line

    def test_a_few_extreme_cells_set_the_raw_angle(self, cells):
        _, phi = self._stripes_and_a_line_of_extremes(cells)
        ang, unc = band_orientation(cells, phi)
        assert angdiff(ang, -40.0) <= unc and angdiff(ang, 30.0) > 3 * unc

    @pytest.mark.parametrize("q", [0.98, 0.99])
    def test_clipped_the_bands_angle_comes_back(self, cells, q):
        plain, phi = self._stripes_and_a_line_of_extremes(cells)
        ang, unc = band_orientation(cells, phi, clip_quantile=q)
        assert angdiff(ang, 30.0) <= unc < 10
        # the clipped field is the plain one but for the line's cells: the same angle to a small part of unc
        assert angdiff(ang, band_orientation(cells, plain, clip_quantile=q)[0]) < 0.2 * unc

    def test_a_field_mostly_zero_is_not_clipped_to_nothing_and_nan_is_refused(self, cells):
        L = np.sqrt(np.linalg.det(cells.cell))
        phi = np.where(np.random.default_rng(3).random(cells.n_faces) < 0.99, 0.0, 1.0)  # 98th percentile: 0
        phi += stripes(cells, 30.0, L / 5) * (phi > 0)
        assert band_orientation(cells, phi, clip_quantile=0.98) == band_orientation(cells, phi)
        phi[0] = np.nan
        with pytest.raises(ValueError, match="1 non-finite"):
            band_orientation(cells, phi)

    def test_quantile_one_is_no_clipping_and_out_of_range_is_refused(self, cells):
        _, phi = self._stripes_and_a_line_of_extremes(cells)
        assert band_orientation(cells, phi, clip_quantile=1.0) == band_orientation(cells, phi)
        for q in (0.0, 1.5):
            with pytest.raises(ValueError, match="clip_quantile"):
                band_orientation(cells, phi, clip_quantile=q)


class TestRasterize:
    def test_equal_cells_get_equal_pixel_counts(self):
        x, r, H = square_lattice(4, 4)
        c = extract_void_cells(x, r, H, *contacts(x, r, H))
        # grid of 2 x 2 pixels per cell, offset from the cell centres: exact assignment
        img = rasterize(c.centroid + 1e-9, np.arange(c.n_faces), H, (8, 8))
        assert np.all(np.bincount(img.astype(int).ravel(), minlength=16) == 4)


def random_band_field(c, theta_deg, spread_deg, rng, noise=0.0):
    """One realisation of a Gaussian random field on the cells' centroids whose power lies on the cell's
    wave-vector lattice at band angles ~ N(theta, spread) and wavelengths L/8 - L/3, plus white noise."""
    H = c.cell
    L = np.sqrt(np.linalg.det(H))
    G = 2 * np.pi * np.linalg.inv(H).T
    m = np.array([(a, b) for a in range(-12, 13) for b in range(0, 13) if (b > 0 or a > 0)], float)
    k = m @ G.T
    kk = np.hypot(k[:, 0], k[:, 1])
    band = np.rad2deg(np.arctan2(k[:, 1], k[:, 0])) + 90.0
    dev = (band - theta_deg + 90) % 180 - 90
    power = np.exp(-0.5 * (dev / spread_deg) ** 2) * ((2 * np.pi / kk >= L / 8) & (2 * np.pi / kk <= L / 3))
    amp = np.sqrt(power) * rng.standard_normal((2, len(k)))
    ph = c.centroid @ k.T
    return (np.cos(ph) @ amp[0] + np.sin(ph) @ amp[1]) + noise * rng.standard_normal(c.n_faces)


def isotropic_field(c, corr, rng):
    """One realisation of an isotropic Gaussian random field (power exp(-(k corr)^2 / 2)) on the centroids."""
    G = 2 * np.pi * np.linalg.inv(c.cell).T
    m = np.array([(a, b) for a in range(-20, 21) for b in range(0, 21) if (b > 0 or a > 0)], float)
    k = m @ G.T
    amp = np.sqrt(np.exp(-0.5 * (np.hypot(k[:, 0], k[:, 1]) * corr) ** 2)) * rng.standard_normal((2, len(k)))
    ph = c.centroid @ k.T
    return np.cos(ph) @ amp[0] + np.sin(ph) @ amp[1]


class TestUncertainty:
    """The reported standard error is the scatter of the angle over realisations of one random field."""

    @pytest.mark.parametrize("spread", [8.0, 25.0])
    def test_standard_error_matches_the_scatter_over_realisations(self, cells, spread):
        rng = np.random.default_rng(11)
        angles, errors, widths = [], [], []
        for _ in range(30):
            a, _, d = band_orientation(cells, random_band_field(cells, 35.0, spread, rng, noise=0.5),
                                       bootstrap=100, return_details=True)
            angles.append(a)
            errors.append(d["standard_error_deg"])
            widths.append(d["peak_width_deg"])
        scatter = np.sqrt(np.mean(((np.asarray(angles) - 35.0 + 90) % 180 - 90) ** 2))
        ratio = scatter / np.sqrt(np.mean(np.square(errors)))
        assert 0.7 < ratio < 1.4, (scatter, np.mean(errors))
        if spread == 8.0:  # the old measure, the peak's width, is several times the scatter of a narrow band
            assert np.mean(widths) > 2 * scatter


class TestSignificance:
    def test_noise_is_not_a_band(self, cells):
        ps = [band_orientation(cells, np.random.default_rng(seed).standard_normal(cells.n_faces), null_samples=49,
                               bootstrap=0, return_details=True)[2]["p"] for seed in range(10)]
        assert sum(p <= 0.05 for p in ps) <= 2 and np.median(ps) > 0.2, ps

    @pytest.mark.parametrize("sheared", [False, True])
    def test_spatial_correlation_is_not_a_band(self, sheared):
        """Isotropic fields correlated over a tenth of the cell: smooth, so they beat shuffled values, but they
        have no direction (a null that shuffled the values among the cells gave p = 0.01 for all of them)."""
        cells = _cells(sheared)
        rng = np.random.default_rng(3)
        L = np.sqrt(np.linalg.det(cells.cell))
        ps = [band_orientation(cells, isotropic_field(cells, L / 10, rng), null_samples=49, bootstrap=0,
                               return_details=True)[2]["p"] for _ in range(20)]
        assert sum(p <= 0.05 for p in ps) <= 2 and np.median(ps) > 0.2, ps

    @pytest.mark.parametrize("field", ["stripes", "band"])
    def test_a_band_under_noise_is(self, cells, field):
        L = np.sqrt(np.linalg.det(cells.cell))
        rng = np.random.default_rng(5)
        phi = (stripes(cells, 40.0, L / 4) + rng.standard_normal(cells.n_faces) if field == "stripes"
               else random_band_field(cells, 40.0, 8.0, rng, noise=0.5))
        ang, unc, d = band_orientation(cells, phi, null_samples=49, return_details=True)
        assert d["p"] == pytest.approx(1 / 50)
        assert angdiff(ang, 40.0) <= 3 * unc

    def test_the_same_field_gets_the_same_numbers(self, cells):
        phi = np.random.default_rng(7).standard_normal(cells.n_faces)
        a = band_orientation(cells, phi, null_samples=19, return_details=True)
        b = band_orientation(cells, phi, null_samples=19, return_details=True)
        assert a[:2] == b[:2] and a[2]["p"] == b[2]["p"]
