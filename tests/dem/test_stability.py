"""Critical time step estimate and instability detection."""
import numpy as np
import pytest

from pipeline.dem import CellControl, ContactLaw, InstabilityError, Simulation, critical_time_step
from pipeline.dem.contact import ERR_JUMP, ERR_NONFINITE, OK
from pipeline.dem.kernels import Features, step_kernels

from .helpers import D50, KN, KT, RHO, THICK

CTRL = CellControl(("stress", "strain"), strain_rate=(0.0, 1.0), target_stress=(2.5e6, 0.0))


def test_paper_values():
    r = 0.5 * D50 * np.array([0.5, 1.0, 1.5])
    dtc = critical_time_step(r, RHO, THICK, KN, KT)
    m_min = RHO * np.pi * (0.25 * D50) ** 2 * THICK
    assert dtc == pytest.approx(2 * np.sqrt(m_min / (5 * (2 * KN + 6 * KT))))
    assert 1.7e-6 < dtc < 1.9e-6  # the paper's dt = 1e-6 s is ~0.56 x the estimate
    # frictionless: reduces to 2 sqrt(m_min / (10 kn))
    assert critical_time_step(r, RHO, THICK, KN, 0.0) == pytest.approx(2 * np.sqrt(m_min / (10 * KN)))


def _agitated(packing, dt):
    st = dict(packing)
    st["velocities"] = np.random.default_rng(0).normal(0, 0.05, packing["velocities"].shape)
    law = ContactLaw(KN, KT, 0.5)
    return Simulation.from_state(st, density=RHO, thickness=THICK, law=law, dt=dt)


def test_half_critical_is_stable(packing):
    dtc = _agitated(packing, 1e-6).critical_time_step()
    sim = _agitated(packing, 0.5 * dtc)
    rec = sim.run(6000, CTRL, record_every=1000)
    assert np.all(np.isfinite(rec["kinetic_energy"]))
    assert rec["max_overlap"].max() < 0.05 * D50


@pytest.mark.parametrize("factor", [4.0, 8.0])
def test_large_dt_raises_before_nan(packing, factor):
    dtc = _agitated(packing, 1e-6).critical_time_step()
    sim = _agitated(packing, factor * dtc)
    good = sim.state()
    with pytest.raises(InstabilityError) as ei:
        sim.run(20000, CTRL, record_every=50)
    err = ei.value
    assert isinstance(err, RuntimeError)
    assert err.cause in ("overlap", "non-finite", "jump", "energy")
    assert err.step > good["step"]
    assert err.cause == "energy" or (err.particle is not None) or (err.contact is not None)
    assert "critical estimate" in str(err) and f"{factor:.2g} x" in str(err)
    # rolled back to the start of the failing block: everything finite
    st = sim.state()
    for k, v in st.items():
        if np.asarray(v).dtype.kind == "f":
            assert np.all(np.isfinite(v)), k
    assert st["step"] < err.step


def test_slow_instability_caught_by_energy_balance(packing):
    """Frictionless and undamped at 1.6 x the estimate the packing heats up slowly (energy is created,
    no single disc jumps); the block-wise energy balance flags it."""
    law = ContactLaw(KN, KT, 0.0)
    dtc = critical_time_step(packing["radii"], RHO, THICK, KN, 0.0)
    sim = Simulation.from_state(packing, density=RHO, thickness=THICK, law=law, dt=1.6 * dtc)
    with pytest.raises(InstabilityError) as ei:
        sim.run(30000, CTRL, record_every=1000)
    assert ei.value.cause == "energy"  # without the energy check the run goes on to an overlap ~3000 steps later
    assert "1.6 x the critical estimate" in str(ei.value)


def test_coincident_discs_are_refused_with_their_numbers():
    """Two discs on the same spot: |b| = 0 divides by zero in the contact law (numpy error model: nan, no
    exception); the Simulation refuses the configuration and names the discs."""
    pos = np.array([[0.01, 0.01], [0.01, 0.01], [0.03, 0.03]])
    with pytest.raises(ValueError, match=r"discs 0 and 1 sit on the same spot"):
        Simulation(pos, np.full(3, 0.5 * D50), np.diag([0.04, 0.04]), density=RHO, thickness=THICK,
                   law=ContactLaw(KN, KT, 0.5, normal_damping=0.1), dt=1e-6)


def test_non_finite_stress_stops_the_servo_before_it_spreads(packing):
    sim = _agitated(packing, 1e-6)
    sim._M[0, 0] = np.nan  # as if a force had gone non-finite
    before = sim.state()
    with pytest.raises(InstabilityError, match="cell rate is NaN") as exc:
        sim.run(5, CTRL, record_every=5)
    assert exc.value.cause == "non-finite"
    after = sim.state()
    for k in ("positions", "cell", "velocities"):
        np.testing.assert_array_equal(after[k], before[k])  # rolled back, nothing NaN


def test_a_failed_block_rolls_back_exactly_after_earlier_blocks(packing):
    """The backup a failed block rolls back to is taken into the arrays of the blocks before it (and only the
    pairs in use are copied): after three good blocks, a block that fails at its first step leaves every entry
    of the state exactly as it was at that block's start."""
    sim = _agitated(packing, 1e-6)
    sim.run(300, CTRL, record_every=100)
    sim._v[3] = [2e3, 0.0]  # disc 3 would cross half a diameter in one step
    before = sim.state()
    with pytest.raises(InstabilityError) as exc:
        sim.run(100, CTRL, record_every=100)
    assert exc.value.cause in ("jump", "overlap")
    after = sim.state()
    assert set(after) == set(before)
    for k in before:
        np.testing.assert_array_equal(after[k], before[k], err_msg=k)
    from .test_memory import root
    assert root(sim._s) is root(sim._nl.spring) is root(sim._fpair)  # the restored arrays packed again
    sim._v[3] = 0.0
    sim.run(100, CTRL, record_every=100)  # and the rolled-back state runs on


@pytest.mark.parametrize("bad, cause", [((7, 9), "jump"), ((9, 7), "non-finite")])
def test_the_kick_reports_the_first_failing_disc(bad, cause):
    """The kick checks every disc without stopping (its loop is vector code) and, when one fails, searches
    again for the first: of 20 discs, 7 fails (a jump, or a NaN velocity) and 9 the other way; the kick
    names disc 7 and its cause, and with no failing disc reports none."""
    kick = step_kernels(Features.general(parallel=False)).run_block.py_func.__globals__["_kick_range"]
    n, dt, jump = 20, 1e-6, 0.5
    r = np.full(n, 1e-3)
    args = (np.zeros((n, 2)), np.zeros(n))  # no force, no torque
    v, w = np.full((n, 2), 1.0), np.zeros(n)
    lim = jump * r[0] / dt
    assert kick(0, n, *args, v, w, np.ones(n), np.ones(n), r, 0.0, dt, True, True, jump, False)[1:] == (OK, -1)
    jumper, nan_disc = bad
    v[jumper] = [2.0 * lim, 0.0]
    v[nan_disc] = [np.nan, 0.0]
    code, disc = kick(0, n, *args, v, w, np.ones(n), np.ones(n), r, 0.0, dt, True, True, jump, False)[1:]
    assert disc == 7 and code == {"jump": ERR_JUMP, "non-finite": ERR_NONFINITE}[cause]
    assert kick(10, n, *args, v, w, np.ones(n), np.ones(n), r, 0.0, dt, True, True, jump, False)[1:] == (OK, -1)


def test_non_finite_initial_velocities_are_refused(packing):
    st = dict(packing, velocities=np.array(packing["velocities"], float))
    st["velocities"][3, 1] = np.nan
    with pytest.raises(ValueError, match=r"velocities hold a non-finite value at index \(3, 1\)"):
        Simulation.from_state(st, density=RHO, thickness=THICK, law=ContactLaw(KN, KT, 0.5), dt=1e-6)


@pytest.mark.parametrize("dt", [0.0, -1e-6, np.nan, np.inf])
def test_a_time_step_that_is_not_positive_and_finite_is_refused(packing, dt):
    """dt <= 0 would also turn the skin bound's walk negative (neighbours.bound_advance); refused up front."""
    with pytest.raises(ValueError, match=r"dt must be a positive, finite time step in s"):
        Simulation.from_state(packing, density=RHO, thickness=THICK, law=ContactLaw(KN, KT, 0.5), dt=dt)


@pytest.mark.parametrize("field, value, match", [
    ("friction", np.nan, "ContactLaw.friction must be a finite number"),
    ("normal_damping", np.nan, "ContactLaw.normal_damping must be a finite number"),
    ("kn", np.inf, "ContactLaw.kn must be a finite number"),
])
def test_a_non_finite_law_is_refused(field, value, match):
    kw = dict(kn=KN, kt=KT, friction=0.5, normal_damping=0.1)
    kw[field] = value
    with pytest.raises(ValueError, match=match):
        ContactLaw(**kw)


@pytest.mark.parametrize("kw, match", [
    (dict(max_strain_rate=-5.0), "max_strain_rate must be positive"),
    (dict(max_strain_rate=np.nan), "max_strain_rate must be positive"),
    (dict(servo_gain=-1e-3), "servo_gain must be positive"),
    (dict(target_stress=(np.nan, 0.0)), "target_stress must be two finite numbers"),
    (dict(strain_rate=(0.0, np.inf)), "strain_rate must be two finite numbers"),
])
def test_a_bad_cell_control_is_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        CellControl(("stress", "strain"), **kw)


@pytest.mark.parametrize("kw, match", [
    (dict(radii=[0.5 * D50, np.nan, 0.5 * D50]), r"radii must be positive and finite, in m \(disc 1: nan\)"),
    (dict(radii=[0.5 * D50, 0.5 * D50, np.inf]), r"disc 2: inf"),
    (dict(density=0.0), "density must be positive and finite"),
    (dict(thickness=np.nan), "thickness must be positive and finite"),
])
def test_bad_scene_values_are_refused_before_any_work(kw, match):
    args = dict(radii=np.full(3, 0.5 * D50), density=RHO, thickness=THICK)
    args.update(kw)
    pos = np.array([[0.01, 0.01], [0.02, 0.01], [0.03, 0.03]])
    with pytest.raises(ValueError, match=match):
        Simulation(pos, args["radii"], np.diag([0.04, 0.04]), density=args["density"], thickness=args["thickness"],
                   law=ContactLaw(KN, KT, 0.5, normal_damping=0.1), dt=1e-6)


def test_a_nan_spring_is_named_not_the_discs():
    pos = np.array([[0.01, 0.01], [0.01 + 0.99 * D50, 0.01], [0.03, 0.03]])
    contacts = {"i": [0], "j": [1], "shift": [[0, 0]], "spring": [np.nan]}
    with pytest.raises(ValueError, match=r"initial contact springs are not all finite \(the first at row 0\)"):
        Simulation(pos, np.full(3, 0.5 * D50), np.diag([0.04, 0.04]), density=RHO, thickness=THICK,
                   law=ContactLaw(KN, KT, 0.5, normal_damping=0.1), dt=1e-6, contacts=contacts)


class TestServoLoopGain:
    """Simulation.servo_loop_gain against the servo itself: the cell rate's step-to-step change is multiplied by
    about -G each step, so it dies out below G = 1 and grows above (the dashpots and the springs' affine stiffness
    both count: without the springs' part the unstable case would read below 1)."""

    @staticmethod
    def _control(gain, target, axes=1):
        return CellControl(("stress", "strain" if axes == 1 else "stress"), strain_rate=(0.0, 0.0),
                           target_stress=(target, target if axes == 2 else 0.0), servo_gain=gain,
                           max_strain_rate=np.inf)

    @pytest.mark.parametrize("axes", [1, 2], ids=["one axis", "two axes"])
    @pytest.mark.parametrize("G", [0.9, 1.1])
    def test_the_cell_rate_flips_sign_every_step_and_grows_iff_the_gain_passes_one(self, packing, G, axes):
        """With two stress axes a step in both targets drives the isotropic mode, whose eigenvalue (~4/3 of one
        axis's) is G."""
        from pipeline.dem.measure import servo_response
        law = ContactLaw(KN, KT, 0.0, normal_damping=0.3)
        sim = Simulation.from_state(packing, density=RHO, thickness=THICK, law=law, dt=1e-6)
        s0 = np.trace(sim.measure()["stress"]) / 2
        per_gain = sim.servo_loop_gain(self._control(1.0, s0, axes))  # G is proportional to the servo gain
        control = self._control(G / per_gain, s0 * (1 + 1e-4), axes)  # a small step in the target starts the servo
        assert sim.servo_loop_gain(control) == pytest.approx(G)
        rates = []
        for _ in range(40):
            sim.run(1, control, record_every=1)
            st = sim.state()
            rates.append(np.mean((np.diag(st["cell_rate"]) / np.diag(st["cell"]))[:axes]))
        change = np.diff(rates)[10:]
        assert np.all(change[1:] * change[:-1] < 0)  # flips sign every step
        growth = np.median(np.abs(change[2:] / change[:-2])) ** 0.5  # per step
        assert growth == pytest.approx(G, abs=0.03)  # the root of lambda^2 - (1 - a - G_d) lambda - G_d near -G
        if G > 1 and axes == 1:
            nl = sim._nl
            D, _ = servo_response(nl.meta[0], nl.i, nl.j, nl.S, sim._s, sim._H, sim._inv_m, sim._inc, sim._delta,
                                  nl.spring, KN, KT, 0.0, 0.3, 0.0, THICK)
            assert control.servo_gain * THICK / (KN * sim.dt) * D[0, 0] < 1.0

    def test_none_without_a_stress_axis(self, packing):
        sim = Simulation(packing["positions"], packing["radii"], packing["cell"], density=RHO, thickness=THICK,
                         law=ContactLaw(KN, KT, 0.0, 0.3), dt=1e-6)
        assert sim.servo_loop_gain() == 0.0  # no control run yet
        assert sim.servo_loop_gain(CellControl(("strain", "strain"), strain_rate=(0.0, 1.0))) == 0.0
        assert sim.servo_loop_gain(self._control(0.1, 1e6)) > 0.0

    @pytest.mark.parametrize("mode", [("stress", "strain"), ("stress", "stress")], ids=["one axis", "two axes"])
    def test_the_config_estimate_lies_near_the_measured_gain(self, packing, mode):
        """servo_loop_gain_estimate (the config's check: Z = 5 contacts per disc of the d50 size, no grading) against
        the gain measured in a dense frictionless packing (Z = 4.3, sizes uniform in 0.5 - 1.5 d50, whose larger
        discs weigh more than the paper grading's: there the estimate is 1.0 - 1.2 x the stages' gains)."""
        from pipeline.dem import servo_loop_gain_estimate
        law = ContactLaw(KN, KT, 0.0, normal_damping=0.3)
        sim = Simulation.from_state(packing, density=RHO, thickness=THICK, law=law, dt=1e-6)
        control = CellControl(mode, strain_rate=(0.0, 0.0), target_stress=(2.5e6, 2.5e6), servo_gain=0.1)
        measured = sim.servo_loop_gain(control)
        estimate = servo_loop_gain_estimate(servo_gain=0.1, dt=1e-6, kn=KN, kt=KT, normal_damping=0.3,
                                            tangential_damping=0.0, friction=0.0, axes=mode.count("stress"),
                                            mass=RHO * np.pi * (D50 / 2) ** 2 * THICK)
        assert 0.9 * measured < estimate < 1.5 * measured
