"""stages/biaxial.py: the energy-balance metrics and their "stopped closing" flag."""
from pathlib import Path

import numpy as np
import xarray as xr

from pipeline.dem import CellControl, Simulation
from pipeline.config import load_config
from stages.biaxial import ENERGY_TERMS, _metrics, _snapshot, energy_closure, overlapping

GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "smoke" / "biaxial.nc"
SMOKE = Path(__file__).resolve().parents[2] / "configs" / "smoke.yaml"


def _series(n=50, leak_from=None, leak=0.0):
    """A balanced synthetic run: work splits into elastic, kinetic and each dissipation; from record
    ``leak_from`` on, ``leak`` x W appears as extra kinetic energy (energy created)."""
    eps = np.linspace(0.0, 0.1, n)
    w = 1e3 * eps + 5.0 * eps ** 2
    parts = {"elastic_normal": 0.2 * w + 3.0, "elastic_tangential": 0.1 * w, "kinetic_energy": 0.01 * w + 0.5,
             "rotational_kinetic_energy": 0.005 * w, "friction_dissipation": 0.5 * w,
             "viscous_dissipation_normal": 0.1 * w, "viscous_dissipation_tangential": 0.05 * w,
             "local_damping_dissipation": 0.035 * w}
    if leak_from is not None:
        parts["kinetic_energy"] = parts["kinetic_energy"] + np.where(np.arange(n) >= leak_from, leak * w, 0.0)
    v = {"axial_strain": ("record", eps), "boundary_work": ("record", w)}
    v.update({k: ("record", x) for k, x in parts.items()})
    assert set(ENERGY_TERMS) <= set(v)
    return xr.Dataset(v)


class TestEnergyClosure:
    def test_balanced_run_closes(self):
        m = energy_closure(_series(), 0.01)
        assert m["energy_closure_residual"] < 1e-12 and m["energy_closure_worst"] < 1e-12
        assert m["energy_balance_closed"] is True and m["energy_balance_broken_at_axial_strain"] is None
        # the terms are counted from the first record (the offsets of stored energy cancel)
        assert np.isclose(m["energy_stored_change_J"], 0.315 * m["energy_boundary_work_J"])
        assert np.isclose(m["energy_dissipated_J"], 0.685 * m["energy_boundary_work_J"])

    def test_flags_where_it_stops_closing(self):
        ds = _series(leak_from=30, leak=-0.05)  # 5 % of W missing from record 30 on
        m = energy_closure(ds, 0.01)
        assert m["energy_balance_closed"] is False
        assert m["energy_balance_broken_at_axial_strain"] == ds.axial_strain.values[30]
        assert np.isclose(m["energy_closure_worst"], 0.05) and np.isclose(m["energy_closure_residual"], 0.05)
        assert energy_closure(ds, 0.06)["energy_balance_closed"] is True  # the tolerance decides

    def test_a_transient_break_is_still_flagged(self):
        ds = _series()
        ke = ds.kinetic_energy.values.copy()
        ke[20] += 0.2 * ds.boundary_work.values[20]  # one bad record, balanced again at the end
        ds["kinetic_energy"] = ("record", ke)
        m = energy_closure(ds, 0.01)
        assert m["energy_closure_residual"] < 1e-12
        assert m["energy_balance_closed"] is False and np.isclose(m["energy_closure_worst"], 0.2)

    def test_records_before_the_work_builds_up_are_not_judged(self):
        ds = _series(n=1001)
        ke = ds.kinetic_energy.values.copy()
        ke[1:5] += 1e-2  # absolute noise while W ~ 0.1 J: a ratio of 0.1, but W is below 1 % of its final value
        ds["kinetic_energy"] = ("record", ke)
        m = energy_closure(ds, 0.01)
        assert m["energy_balance_closed"] is True and m["energy_closure_worst"] < 1e-3
        ds["kinetic_energy"] = ("record", np.where(np.arange(1001) == 20, ke + 5e-2, ke))  # W(20) = 2 J: judged, 2.5 %
        assert energy_closure(ds, 0.01)["energy_balance_closed"] is False

    def test_the_engine_closes_it_on_the_smoke_run(self):
        with xr.open_dataset(GOLDEN) as ds:
            m = energy_closure(ds.load(), 0.01)
        assert m["energy_boundary_work_J"] > 0
        assert m["energy_balance_closed"] is True and m["energy_closure_residual"] < 1e-2, m


class TestCriticalState:
    """critical_stress_ratio_mean averages eps22 >= critical_state_fraction x final_axial_strain; a window that holds
    the peak is flagged (the smoke run's 6 % of strain: window from 3.6 %, peak at 5.5 %)."""

    def _metrics(self, *overrides):
        cfg = load_config(SMOKE, list(overrides))
        with xr.open_dataset(GOLDEN) as ds:
            return _metrics(cfg, ds.load(), {"rate": 1.0, "n_total": 1}), ds.axial_strain.values, ds.stress_ratio.values

    def test_a_window_that_holds_the_peak_is_flagged(self):
        m, eps, q = self._metrics()
        assert eps[np.argmax(q)] == m["axial_strain_at_peak"] > 0.6 * 0.06
        assert m["critical_state_after_peak"] is False

    def test_a_window_after_the_peak_is_not(self):
        m, eps, q = self._metrics("biaxial.critical_state_fraction=0.95")  # from 5.7 %
        assert m["critical_state_after_peak"] is True
        assert np.isclose(m["critical_stress_ratio_mean"], q[eps >= 0.95 * 0.06].mean(), rtol=0, atol=1e-15)
        assert m["critical_stress_ratio_mean"] < m["peak_stress_ratio"]


class TestSnapshotContacts:
    """The first snapshot of a pair lists the contacts with overlap > 0 (the void-cell graph's edges)."""

    def _separating_pair(self, approach):
        from pipeline.dem import ContactLaw
        from tests.dem.helpers import KN, KT, RHO, THICK
        r, side = 1.5e-3, 0.05
        overlap = 1e-8  # m: a dashpot force of beta_n = 0.5 at 0.1 m/s is ~300 x kn * overlap
        pos = np.array([[0.02, 0.025], [0.02 + 2 * r - overlap, 0.025]])
        law = ContactLaw(KN, KT, 0.5, normal_damping=0.5)
        sim = Simulation(pos, [r, r], np.diag([side, side]), density=RHO, thickness=THICK, law=law, dt=1e-9,
                         velocities=[[approach / 2, 0.0], [-approach / 2, 0.0]])
        sim.run(1, CellControl(("strain", "strain")), record_every=1)
        return sim

    def test_a_separating_contact_with_no_normal_force_is_an_edge(self):
        sim = self._separating_pair(-0.1)  # moving apart
        st = sim.state()
        assert st["contact_normal_force"].tolist() == [0.0]  # the dashpot's pull is clipped
        b = st["cell"] @ (st["reduced"][1] + st["contact_shift"][0] - st["reduced"][0])
        assert 2 * st["radii"][0] - np.hypot(*b) > 0  # still overlapping
        snap = _snapshot(sim, 0, True)
        assert snap["contact_i"].tolist() == [0] and snap["contact_j"].tolist() == [1]

    def test_a_pair_that_has_just_opened_is_not(self):
        sim = self._separating_pair(-0.1)
        sim.run(400, CellControl(("strain", "strain")), record_every=400)  # 40 nm apart: open
        st = sim.state()
        assert not overlapping(st).any()
        assert _snapshot(sim, 0, True)["contact_i"].size == 0

    def test_the_mask_against_the_distances(self):
        rng = np.random.default_rng(3)
        n = 40
        H = np.array([[0.03, 0.004], [0.0, 0.02]])
        st = {"reduced": rng.random((n, 2)), "cell": H, "radii": rng.uniform(1e-3, 3e-3, n),
              "contact_i": rng.integers(0, n, 200), "contact_j": rng.integers(0, n, 200),
              "contact_shift": rng.integers(-1, 2, (200, 2))}
        b = (st["reduced"][st["contact_j"]] + st["contact_shift"] - st["reduced"][st["contact_i"]]) @ H.T
        gap = np.hypot(b[:, 0], b[:, 1]) - st["radii"][st["contact_i"]] - st["radii"][st["contact_j"]]
        assert (gap < 0).any() and (gap > 0).any()
        np.testing.assert_array_equal(overlapping(st), gap < 0)
