"""Test helpers: scenes and a small dense packing made by servo compression."""
import numpy as np

from pipeline.dem import CellControl, ContactLaw, Simulation

D50 = 3e-3
RHO = 2000.0
THICK = 1.0
KN = 2.5e8
KT = 0.25 * KN


def random_gas(n, solid_fraction=0.4, seed=0, d50=D50, aspect=1.0):
    """Non-overlapping random discs (diameters 0.5..1.5 d50) in a rectangular cell (random sequential addition)."""
    rng = np.random.default_rng(seed)
    r = np.sort(0.5 * d50 * rng.uniform(0.5, 1.5, n))[::-1].copy()
    area = np.sum(np.pi * r ** 2) / solid_fraction
    lx = np.sqrt(area * aspect)
    ly = area / lx
    H = np.diag([lx, ly])
    pos = np.zeros((n, 2))
    for k in range(n):
        for _ in range(10000):
            p = rng.random(2) * [lx, ly]
            d = pos[:k] - p
            d -= np.round(d / [lx, ly]) * [lx, ly]
            if k == 0 or np.all(np.hypot(d[:, 0], d[:, 1]) > r[:k] + r[k]):
                pos[k] = p
                break
        else:
            raise RuntimeError("could not place disc")
    return pos, r, H


def dense_packing(n=100, pressure=2.5e6, seed=0, friction=0.0, steps=40000, aspect=1.0):
    """Frictionless servo compression of a random gas to an isotropic pressure; returns the Simulation."""
    pos, r, H = random_gas(n, seed=seed, aspect=aspect)
    law = ContactLaw(KN, KT, friction, normal_damping=0.3, local_damping=0.5)
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-6)
    ctrl = CellControl(("stress", "stress"), target_stress=(pressure, pressure), servo_gain=2e-3,
                       max_strain_rate=50.0)
    sim.run_until(ctrl, done=lambda m: (m["unbalanced_force_ratio"] < 1e-3
                                        and abs(m["stress"][0, 0] / pressure - 1) < 1e-3
                                        and abs(m["stress"][1, 1] / pressure - 1) < 1e-3),
                  check_every=1000, max_steps=steps)
    return sim


def assert_same_state(a, b):
    """Two Simulations hold bit-identical states and measures (after a run with neighbour rebuilds)."""
    assert a._nl.meta[2] > 1  # the list was rebuilt during the run
    sa, sb = a.state(), b.state()
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
    ma, mb = a.measure(), b.measure()
    for k in ma:
        np.testing.assert_array_equal(ma[k], mb[k], err_msg=k)
