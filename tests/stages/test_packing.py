"""stages/packing.py: the random gas's numbering along a Morton curve, when the stage applies it, and a ringing servo."""
import re

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pipeline.config import load_config
from pipeline.dem.space import spatial_order
from stages import packing


def _gas(n, seed=3, solid_fraction=0.45):
    rng = np.random.default_rng(seed)
    radii = rng.uniform(0.5, 1.5, n)
    side = float(np.sqrt(np.sum(np.pi * radii ** 2) / solid_fraction))
    return packing.random_gas(radii, side, rng), radii, side


def _neighbour_gaps(positions, radii, side, reach=1.5):
    """|i - j| over the disc pairs closer than reach (r_i + r_j), found across the periodic boundary."""
    tree = cKDTree(np.mod(positions, side), boxsize=side)
    pairs = tree.query_pairs(2.0 * reach * radii.max(), output_type="ndarray")
    d = positions[pairs[:, 1]] - positions[pairs[:, 0]]
    d -= side * np.round(d / side)
    near = np.hypot(d[:, 0], d[:, 1]) < reach * (radii[pairs[:, 0]] + radii[pairs[:, 1]])
    assert near.sum() > len(radii)  # a gas at 0.45 has more near pairs than discs
    return np.abs(pairs[near, 1] - pairs[near, 0])


class _Stop(Exception):
    """Raised in place of the compaction: the stage's numbering is decided before it."""


class TestNumberAlongCurve:
    def test_the_same_discs_in_curve_order(self):
        pos, radii, side = _gas(1500)
        p2, r2 = packing.number_along_curve(pos, radii, side)
        rows = lambda p, r: np.sort(np.column_stack([p, r]).view("f8,f8,f8"), axis=0)  # noqa: E731
        assert np.array_equal(rows(pos, radii), rows(p2, r2))  # a permutation of the (x, y, r) rows
        assert np.array_equal(spatial_order(p2, np.diag([side, side])), np.arange(len(r2)))  # already in order

    def test_neighbours_get_nearby_numbers(self):
        pos, radii, side = _gas(1500)
        before = _neighbour_gaps(pos, radii, side)
        after = _neighbour_gaps(*packing.number_along_curve(pos, radii, side), side)
        n = len(radii)
        # placement order is random in space: a neighbour's number is anywhere (median gap ~ 0.29 n)
        assert np.median(before) > 0.2 * n
        assert np.median(after) < 0.02 * n and np.mean(after < 0.05 * n) > 0.8


class TestStageNumbering:
    @pytest.fixture(scope="class")
    def packings(self):
        """The stage at 200 discs with the default threshold (above 200: placement order) and with 0 (always)."""
        cfg = load_config("configs/smoke.yaml")
        cfg = cfg.model_copy(update={"scene": cfg.scene.model_copy(update={"particles": 200})})
        out = {}
        for label, threshold in (("default", cfg.packing.morton_numbering_min_particles), ("always", 0)):
            c = cfg.model_copy(update={"packing": cfg.packing.model_copy(
                update={"morton_numbering_min_particles": threshold})})
            out[label] = packing.compute(c, {}).dataset
        return out

    def test_default_threshold_is_above_the_paper_scene(self):
        paper = load_config("configs/paper.yaml")
        assert paper.packing.morton_numbering_min_particles > paper.scene.particles

    @pytest.mark.parametrize("threshold, along_curve", [(200, True), (201, False)])
    def test_the_threshold_counts_the_discs(self, monkeypatch, threshold, along_curve):
        """A scene of exactly the threshold's discs is numbered along the curve; one fewer is not (the
        compaction is skipped: the numbering happens before it)."""
        calls = []
        monkeypatch.setattr(packing, "number_along_curve", lambda p, r, side: calls.append(len(r)) or (p, r))
        def stop(*a, **k):
            raise _Stop

        monkeypatch.setattr(packing, "compact", stop)
        cfg = load_config("configs/smoke.yaml")
        cfg = cfg.model_copy(update={"scene": cfg.scene.model_copy(update={"particles": 200}),
                                     "packing": cfg.packing.model_copy(
                                         update={"morton_numbering_min_particles": threshold})})
        with pytest.raises(_Stop):
            packing.compute(cfg, {})
        assert calls == ([200] if along_curve else [])

    def test_numbered_along_the_curve_only_from_the_threshold(self, packings):
        gaps = {}
        for label, ds in packings.items():
            ci, cj = ds["contact_i"].values, ds["contact_j"].values
            gaps[label] = np.median(np.abs(cj.astype(np.int64) - ci))
        assert gaps["always"] < 0.05 * 200 < 0.2 * 200 < gaps["default"]
        # the same drawn discs either way
        assert np.array_equal(np.sort(packings["always"]["radii"].values), np.sort(packings["default"]["radii"].values))


class TestRingingServo:
    """A packing whose servo rings (allowed past the config's check) stops with a message that blames the servo,
    names its config field and says how far to lower it, not the time step (0.016 x its critical estimate here)."""

    def test_stops_naming_packing_servo_gain(self):
        from pipeline.dem import InstabilityError
        cfg = load_config("configs/smoke.yaml", ["scene.particles=100", "scene.d50=0.08",
                                                 "integration.allow_unstable_servo=true"])
        assert cfg.servo_loop_gains["packing"] > 1.5
        with pytest.raises(InstabilityError) as ei:
            packing.compute(cfg, {})
        err = ei.value
        assert err.servo_loop_gain >= 0.9 and err.cause == "energy"
        msg = str(err)
        assert "the stress servo's loop gain is" in msg and "critical estimate" not in msg
        suggested = float(re.search(r"lower packing\.servo_gain \(now 0\.05\) to ([\d.e-]+) or less", msg).group(1))
        assert suggested < cfg.packing.servo_gain / err.servo_loop_gain and msg.endswith("or contact.normal_damping")
