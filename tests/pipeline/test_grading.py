"""The grading fit honours d_min, d_max, the number median and Cu at once."""
import numpy as np
import pytest

from pipeline.grading import achievable_cu, fit_grading, grading_percentile, grading_summary


class TestPercentile:
    def test_uniform_by_number_matches_analytic(self):
        # uniform on [0.5, 1.5]: d10 = 0.6, d50 = 1.0, d60 = 1.1 by number (physics.md)
        d = np.linspace(0.5, 1.5, 200001)
        assert grading_percentile(d, 10, "number") == pytest.approx(0.6, abs=1e-4)
        assert grading_percentile(d, 60, "number") == pytest.approx(1.1, abs=1e-4)

    def test_uniform_by_area_matches_analytic(self):
        # area CDF of a number-uniform law: (d^3 - 0.125) / (3.375 - 0.125)
        d = np.linspace(0.5, 1.5, 200001)
        d10 = (0.125 + 0.1 * 3.25) ** (1 / 3)
        d60 = (0.125 + 0.6 * 3.25) ** (1 / 3)
        assert grading_percentile(d, 10, "area") == pytest.approx(d10, abs=1e-4)
        assert grading_summary(d)["cu_area"] == pytest.approx(d60 / d10, abs=1e-3)
        assert d60 / d10 == pytest.approx(1.66, abs=0.01)


class TestFit:
    @pytest.mark.parametrize("weighting", ["area", "number"])
    @pytest.mark.parametrize("n", [300, 4000])
    def test_paper_facts_hold_on_the_sample(self, weighting, n):
        g = fit_grading(3e-3, 0.5, 1.5, 1.69, weighting)
        d = g.sample(n, np.random.default_rng(0))
        s = grading_summary(d)
        assert s["d_min"] == pytest.approx(1.5e-3, rel=1e-12)
        assert s["d_max"] == pytest.approx(4.5e-3, rel=1e-12)
        assert s["d50_number"] == pytest.approx(3e-3, rel=1e-9)
        assert s[f"cu_{weighting}"] == pytest.approx(1.69, abs=0.02)

    def test_sample_is_a_permutation_of_the_quantiles(self):
        g = fit_grading(1.0, 0.5, 1.5, 1.69, "area")
        a = g.sample(100, np.random.default_rng(1))
        b = g.sample(100, np.random.default_rng(2))
        assert not np.array_equal(a, b)
        assert np.array_equal(np.sort(a), np.sort(b))

    def test_uniform_is_the_unit_shape(self):
        cu_uniform = grading_summary(np.linspace(0.5, 1.5, 20001))["cu_area"]
        assert fit_grading(1.0, 0.5, 1.5, cu_uniform, "area").shape == pytest.approx(1.0, rel=1e-3)

    def test_impossible_cu_is_refused_with_the_valid_range(self):
        lo, hi = achievable_cu(0.5, 1.5, "area")
        assert 1.0 < lo < 1.69 < hi
        with pytest.raises(ValueError, match="valid range"):
            fit_grading(1.0, 0.5, 1.5, hi + 0.5, "area")
