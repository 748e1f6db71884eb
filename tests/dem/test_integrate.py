"""Time integration, cell control and energy bookkeeping on small packings."""
import numpy as np
import pytest

from pipeline.bench.scene import hex_scene
from pipeline.dem import CellControl, ContactLaw, Simulation
from pipeline.dem.contact import DISC_BLOCK

from .helpers import KN, KT, RHO, THICK

FIXED = CellControl(("strain", "strain"))
_DISS = ("friction_dissipation", "viscous_dissipation_normal", "viscous_dissipation_tangential",
         "local_damping_dissipation")


def _sim(state, law, dt=1e-6, **kw):
    return Simulation.from_state(state, density=RHO, thickness=THICK, law=law, dt=dt, **kw)


def _with_velocities(state, scale, seed=0):
    st = dict(state)
    st["velocities"] = np.random.default_rng(seed).normal(0, scale, state["velocities"].shape)
    st["spins"] = np.random.default_rng(seed + 1).normal(0, scale / 1e-3, state["spins"].shape)
    return st


def test_energy_conserved_without_damping(packing):
    """Frictionless, undamped, fixed cell, agitated packing (KE ~ 5 % of the elastic energy, many contact
    changes): KE(v^{n+1/2}) + elastic energy stays within 2e-4 of its initial value over 20000 steps at
    dt = 0.2 x the critical estimate (the leapfrog error is O(dt^2) and does not drift)."""
    sim = _sim(_with_velocities(packing, 0.5), ContactLaw(KN, KT, 0.0), dt=5e-7)
    assert sim.dt < 0.25 * sim.critical_time_step()
    m0 = sim.measure()
    e0 = m0["elastic_normal"] + m0["kinetic_energy"]
    rec = sim.run(20000, FIXED, record_every=500)
    e = rec["elastic_normal"] + rec["kinetic_energy"]
    assert m0["kinetic_energy"] > 0.01 * e0
    assert np.abs(e / e0 - 1).max() < 2e-4
    assert np.all(rec["boundary_work"] == m0["boundary_work"])  # a fixed cell does no work


def test_momentum_conserved(packing):
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.3, tangential_damping=0.3)
    sim = _sim(_with_velocities(packing, 0.3), law)
    p0 = (sim._m[:, None] * sim.state()["velocities"]).sum(0)
    scale = (sim._m[:, None] * np.abs(sim.state()["velocities"])).sum()
    sim.run(5000, FIXED, record_every=1000)
    p1 = (sim._m[:, None] * sim.state()["velocities"]).sum(0)
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-12 * scale)


def test_servo_holds_target_stress(packing):
    law = ContactLaw(KN, KT, 0.5, local_damping=0.3)
    sim = _sim(packing, law)
    ctrl = CellControl(("stress", "stress"), target_stress=(3.0e6, 2.0e6), servo_gain=2e-3, max_strain_rate=20.0)
    rec = sim.run(30000, ctrl, record_every=1000)
    sig = rec["stress"][-5:]
    np.testing.assert_allclose(sig[:, 0, 0], 3.0e6, rtol=5e-3)
    np.testing.assert_allclose(sig[:, 1, 1], 2.0e6, rtol=5e-3)
    # mixed control: y held fixed, x servo
    h_y = sim.cell[1, 1]
    ctrl = CellControl(("stress", "strain"), target_stress=(2.5e6, 0.0), servo_gain=2e-3, max_strain_rate=20.0)
    rec = sim.run(20000, ctrl, record_every=1000)
    assert sim.cell[1, 1] == h_y
    np.testing.assert_allclose(rec["stress"][-3:, 0, 0], 2.5e6, rtol=5e-3)


def test_strain_control_rate_and_reference(packing):
    sim = _sim(packing, ContactLaw(KN, KT, 0.5, local_damping=0.2))
    H0 = sim.cell
    ctrl = CellControl(("strain", "strain"), strain_rate=(-1.0, 2.0))
    sim.run(1000, ctrl, record_every=1000)
    sim.run(1000, ctrl, record_every=500)  # same control: same reference cell
    np.testing.assert_allclose(np.diag(sim.cell), np.diag(H0) * (1 - np.array([-1.0, 2.0]) * 2000 * 1e-6),
                               rtol=1e-12)
    assert sim.cell[0, 1] == H0[0, 1] and sim.cell[1, 0] == H0[1, 0]
    np.testing.assert_array_equal(sim.reference_cell, H0)


def test_energy_balance_closes(packing):
    """W = dE_elastic + dE_kinetic + D_friction + D_viscous + D_local on a frictional, damped
    biaxial compression (4 % axial strain, x servo)."""
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.2, tangential_damping=0.2, local_damping=0.2)
    sim = _sim(packing, law)
    m0 = sim.measure()
    ctrl = CellControl(("stress", "strain"), strain_rate=(0.0, 2.0), target_stress=(2.5e6, 0.0))
    rec = sim.run(20000, ctrl, record_every=2000)

    def energy(m):
        return m["elastic_normal"] + m["elastic_tangential"] + m["kinetic_energy"] + m["rotational_kinetic_energy"]

    work = rec["boundary_work"] - m0["boundary_work"]
    diss = {k: rec[k] - m0[k] for k in _DISS}
    resid = work - (energy(rec) - energy(m0)) - sum(diss.values())
    assert np.all(work > 0)
    assert diss["friction_dissipation"][-1] > 0.05 * work[-1]  # friction matters in this test
    for k in _DISS:
        assert diss[k][-1] > 0
    assert np.abs(resid / work).max() < 1e-3


def test_determinism(packing):
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.1, local_damping=0.1)
    ctrl = CellControl(("stress", "strain"), strain_rate=(0.0, 1.0), target_stress=(2.5e6, 0.0))
    a = _sim(_with_velocities(packing, 0.05), law)
    b = _sim(_with_velocities(packing, 0.05), law)
    a.run(2000, ctrl, record_every=500)
    b.run(2000, ctrl, record_every=1000)
    _assert_same_state(a.state(), b.state())


def test_pair_outputs_of_a_block_equal_those_of_single_steps(packing):
    """The step loop stores the per-pair outputs (forces, torque terms, overlaps, normal forces) on a block's
    last step only: after one block of 300 steps they equal those of 300 blocks of one step, which store them
    every step (serial build)."""
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.1, tangential_damping=0.1, local_damping=0.1)
    ctrl = CellControl(("stress", "strain"), strain_rate=(0.0, 1.0), target_stress=(2.5e6, 0.0))
    st = _with_velocities(packing, 0.5)  # fast enough to rebuild the list on the way
    a, b = _sim(st, law), _sim(st, law)
    a.run(300, ctrl, record_every=300)
    b.run(300, ctrl, record_every=1)
    k = a._nl.n_pairs
    assert k == b._nl.n_pairs and a._nl.meta[2] > 1  # the list was rebuilt on the way
    inc = a._inc[:k] > 0
    np.testing.assert_array_equal(a._inc[:k], b._inc[:k])
    np.testing.assert_array_equal(a._fpair[:k], b._fpair[:k])
    np.testing.assert_array_equal(a._tcp[:k], b._tcp[:k])
    np.testing.assert_array_equal(a._delta[:k][inc], b._delta[:k][inc])
    np.testing.assert_array_equal(a._fn[:k][inc], b._fn[:k][inc])
    assert np.count_nonzero(a._fpair[:k][inc]) > 0 and np.all(a._fpair[:k][~inc] == 0)


def test_skin_bound_changes_no_rebuild(packing, monkeypatch):
    """The step loop measures the displacements only where the speed bound cannot settle the skin test
    (neighbours.bound_advance). A build that measures on every step rebuilds in the same 20-step blocks, ends in
    the same state, and measures on every step where the bound measured on a few."""
    from numba import njit

    from pipeline.dem import integrate, kernels
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.1, local_damping=0.1)
    ctrl = CellControl(("stress", "strain"), strain_rate=(0.0, 1.0), target_stress=(2.5e6, 0.0))
    st = _with_velocities(packing, 0.5)
    a, b = _sim(st, law, skin=0.03e-3), _sim(st, law, skin=0.03e-3)  # a thin skin: many rebuilds
    monkeypatch.setattr(integrate, "rebuild_excluded", njit(lambda u, H, H_ref, skin, r_max: False))
    always = kernels.build(b.features(), cache=False)
    monkeypatch.undo()
    b.kernels = lambda: always
    for _ in range(30):
        a.run(20, ctrl, record_every=20)
        b.run(20, ctrl, record_every=20)
        assert a._nl.meta[2] == b._nl.meta[2]
    assert a._nl.meta[2] > 15
    assert b.displacement_measures == 600 and a.displacement_measures < 150
    _assert_same_state(a.state(), b.state())


def test_inputs_in_any_memory_order(packing):
    """Fortran-ordered or strided inputs (e.g. np.vstack([vx, vy]).T) give the same run as C-ordered ones:
    the kernels read flat views of C-contiguous copies."""
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.1)
    ctrl = CellControl(("stress", "strain"), strain_rate=(0.0, 1.0), target_stress=(2.5e6, 0.0))
    st = _with_velocities(packing, 0.05)
    odd = dict(st, velocities=np.asfortranarray(st["velocities"]), positions=np.asfortranarray(st["positions"]),
               spins=np.repeat(st["spins"], 2)[::2])
    assert not odd["velocities"].flags.c_contiguous and not odd["spins"].flags.c_contiguous
    a, b = _sim(st, law), _sim(odd, law)
    a.run(300, ctrl, record_every=300)
    b.run(300, ctrl, record_every=300)
    _assert_same_state(a.state(), b.state())


def _assert_same_state(sa, sb):
    assert set(sa) == set(sb)
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)


@pytest.mark.parametrize("skin2", [None, 0.05e-3])
def test_exact_restart(packing, skin2):
    """run(a); state; from_state; run(b) == run(a + b) bit for bit, also with a different Verlet skin
    (per-pair forces do not depend on when the list was rebuilt, nor do the sums: see the next test)."""
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.1, tangential_damping=0.1, local_damping=0.1)
    ctrl = CellControl(("stress", "strain"), strain_rate=(0.0, 3.0), target_stress=(2.5e6, 0.0))
    st0 = _with_velocities(packing, 0.05)
    full = _sim(st0, law)
    rec_full = full.run(3000, ctrl, record_every=500)
    part = _sim(st0, law)
    part.run(1000, ctrl, record_every=500)
    cont = _sim(part.state(), law, skin=skin2)
    rec_cont = cont.run(2000, ctrl, record_every=500)
    _assert_same_state(full.state(), cont.state())
    for k in rec_cont:
        np.testing.assert_array_equal(rec_full[k][2:], rec_cont[k], err_msg=k)
    assert full.time == cont.time and full.step == cont.step == int(packing["step"]) + 3000


def test_results_do_not_depend_on_the_skin():
    """Sums run over blocks of first discs and open pairs add nothing, so the Verlet skin (which open pairs
    are listed, and when the list is rebuilt) leaves every result bit-identical, on several disc blocks."""
    pos, r, H = hex_scene(40, n_rows=40, seed=3)  # 1600 discs, ~4800 pairs
    assert len(r) > DISC_BLOCK
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.1, local_damping=0.05)
    ctrl = CellControl(("stress", "strain"), strain_rate=(0.0, 20.0), target_stress=(1e6, 0.0), servo_gain=1e-2,
                       max_strain_rate=50.0)
    v = np.random.default_rng(0).normal(0, 0.5, (len(r), 2))
    runs = []
    for skin in (2e-5, 2e-4):
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-6, skin=skin, velocities=v)
        sim.run(600, ctrl, record_every=200)
        runs.append(sim)
    thin, thick = runs
    assert thin._nl.meta[2] > thick._nl.meta[2] and thin._nl.n_pairs < thick._nl.n_pairs
    _assert_same_state(thin.state(), thick.state())


def test_set_law_switches_friction_on(packing):
    sim = _sim(packing, ContactLaw(KN, KT, 0.0))
    sim.run(100, FIXED, record_every=100)
    assert sim.measure()["elastic_tangential"] == 0.0
    sim.set_law(ContactLaw(KN, KT, 0.5))
    sim.run(500, CellControl(("strain", "strain"), strain_rate=(0.0, 1.0)), record_every=500)
    assert sim.measure()["elastic_tangential"] > 0.0
    assert np.any(sim.state()["spins"] != 0.0)


def test_run_until_and_progress(packing):
    sim = _sim(packing, ContactLaw(KN, KT, 0.5, local_damping=0.3))
    calls = []
    ctrl = CellControl(("stress", "stress"), target_stress=(2.6e6, 2.6e6), servo_gain=2e-3, max_strain_rate=20.0)
    rec = sim.run_until(ctrl, done=lambda m: abs(m["stress"][1, 1] / 2.6e6 - 1) < 2e-3, check_every=500,
                        max_steps=50000, progress=lambda d, n: calls.append((d, n)))
    assert sim.converged and calls[-1][0] == rec["step"][-1] - packing["step"]
    assert rec["stress"].shape == (len(rec["step"]), 2, 2) and rec["cell"].shape[1:] == (2, 2)
    sim.run_until(ctrl, done=lambda m: False, check_every=300, max_steps=600)
    assert not sim.converged


def test_set_law_with_a_new_stiffness_recomputes_the_stress_and_rebases_the_energy_check(packing):
    law = ContactLaw(KN, KT, 0.5, normal_damping=0.1)
    sim = _sim(packing, law)
    sim.run(200, FIXED, record_every=100)
    stiffer = ContactLaw(1.5 * KN, 1.5 * KT, 0.5, normal_damping=0.1)
    sim.set_law(stiffer)
    # the stress of the new law at the same positions, sum f (x) b / V, f = 1.5 kn delta n + spring t on j
    st = sim.state()
    i, j = st["contact_i"], st["contact_j"]
    b = (st["reduced"][j] - st["reduced"][i] + st["contact_shift"]) @ st["cell"].T
    dist = np.hypot(b[:, 0], b[:, 1])
    n = b / dist[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    delta = st["radii"][i] + st["radii"][j] - dist
    f = np.where((delta > 0)[:, None], 1.5 * KN * delta[:, None] * n + st["contact_spring"][:, None] * t, 0.0)
    ref = f.T @ b / (abs(np.linalg.det(st["cell"])) * THICK)
    np.testing.assert_allclose(sim.measure()["stress"], ref, rtol=1e-9)
    sim.run(1000, FIXED, record_every=100)  # no "energy created": the elastic jump is not the integrator's


def test_local_damping_against_the_kick_by_hand():
    """Cundall's local damping, F_local = -alpha |F| sign(v) per component: two frictionless discs pressed along
    x and moving along both axes, one step, against the drift-force-kick sequence written out here."""
    r, alpha, dt, rho, kn = 1.5e-3, 0.3, 1e-7, 2000.0, 2.5e8
    x0 = np.array([[0.02, 0.025], [0.02 + 2 * r - 2e-5, 0.025]])
    v0 = np.array([[0.02, 0.01], [-0.03, 0.01]])
    sim = Simulation(x0, [r, r], np.diag([0.05, 0.05]), density=rho, thickness=1.0,
                     law=ContactLaw(kn, 0.25 * kn, 0.0, local_damping=alpha), dt=dt, velocities=v0)
    sim.run(1, FIXED, record_every=1)
    m = rho * np.pi * r * r
    x1 = x0 + v0 * dt  # drift, then the force at the new positions
    overlap = 2 * r - (x1[1, 0] - x1[0, 0])
    F = np.array([[-kn * overlap, 0.0], [kn * overlap, 0.0]])
    f_local = -alpha * np.abs(F) * np.sign(v0)
    v1 = v0 + (F + f_local) / m * dt
    np.testing.assert_allclose(sim.state()["velocities"], v1, rtol=1e-12, atol=1e-18)
    # the counter: -F_local . (v_old + v_new) / 2 dt, summed
    work = -np.sum(f_local * 0.5 * (v0 + v1) * dt)
    assert work > 0
    assert sim.measure()["local_damping_dissipation"] == pytest.approx(work, rel=1e-12)
