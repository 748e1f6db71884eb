"""Thread-count independence: the parallel kernels use fixed chunks and fixed-order sums, and both builds add
each disc's forces in key order (the serial build scatters them in its pair pass; the parallel build
gathers a disc's pairs from earlier blocks, then walks its own block's pairs the same way), so 1 and 2
numba threads give bit-identical states (scene large enough for several disc blocks)."""
import numba
import numpy as np
import pytest

from pipeline.bench.scene import hex_scene
from pipeline.dem import CellControl, ContactLaw, Simulation
from pipeline.dem import simulation
from pipeline.dem.contact import DISC_BLOCK
from pipeline.dem.kernels import Features, step_kernels

from .helpers import KN, KT, RHO, THICK, assert_same_state, random_gas


def _run(threads, friction=0.5):
    pos, r, H, skin = _scene("several blocks")
    assert len(r) > DISC_BLOCK
    law = ContactLaw(kn=KN, kt=KT, friction=friction, normal_damping=0.1, local_damping=0.05)
    rng = np.random.default_rng(0)
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-6, skin=skin,
                     velocities=rng.normal(0, 0.5, (len(r), 2)))
    control = CellControl(mode=("stress", "strain"), strain_rate=(0.0, 20.0), target_stress=(1e6, 0.0),
                          servo_gain=1e-2, max_strain_rate=50.0)
    sim.threads = threads  # the engine sets numba's thread count for each block
    assert sim._threads_used() == threads
    sim.run(400, control, record_every=150)
    return sim


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
@pytest.mark.parametrize("friction", [0.5, 0.0], ids=["general build", "frictionless build"])
def test_one_and_two_threads_bit_identical(monkeypatch, friction):
    monkeypatch.setattr(simulation, "_MIN_PARTICLES_PER_THREAD", 1)  # really use 2 threads on this small scene
    one, two = _run(1, friction), _run(2, friction)
    assert two.features().parallel and not one.features().parallel
    assert one.features().friction == (friction > 0)
    assert_same_state(one, two)


def _scene(name):
    """(positions, radii, cell, skin) of a scene for the serial/parallel comparison."""
    if name == "several blocks":
        pos, r, H = hex_scene(40, n_rows=40, seed=3)  # 1600 discs, ~4800 pairs
        return pos, r, H, 5e-5
    if name == "self images":
        # a cell narrower than the largest disc: disc 0 presses on its own image (pairs with i == j)
        r = np.array([1.0e-3, 0.6e-3, 0.8e-3])
        H = np.array([[1.9e-3, 0.5e-3], [0.0, 6e-3]])
        return np.array([[0.1, 0.2], [0.6, 0.5], [0.3, 0.8]]) @ H.T, r, H, 3e-4
    pos, r, H = random_gas(40, solid_fraction=0.05, seed=1)  # "no pairs": a dilute gas, a tiny skin
    return pos, r, H, 1e-7


@pytest.mark.parametrize("name", ["several blocks", "self images", "no pairs"])
def test_serial_scatter_equals_parallel_blocks(name):
    """The serial build scatters each pair's force as it goes and kicks per block; the parallel build computes
    all pairs, then per block gathers the pairs of earlier blocks and walks its own. Run directly (no second
    thread needed), they give bit-identical states."""
    pos, r, H, skin = _scene(name)
    law = ContactLaw(kn=KN, kt=KT, friction=0.5, normal_damping=0.1, tangential_damping=0.1, local_damping=0.05)
    control = CellControl(mode=("stress", "strain"), strain_rate=(0.0, 20.0), target_stress=(1e5, 0.0),
                          servo_gain=1e-2, max_strain_rate=50.0)
    sims = []
    for parallel in (False, True):
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-7, skin=skin,
                         velocities=np.random.default_rng(0).normal(0, 0.5, (len(r), 2)))
        k = step_kernels(Features(parallel=parallel))
        sim.kernels = lambda k=k: k
        sim.run(600, control, record_every=200)
        sims.append(sim)
    serial, parallel = sims
    if name == "self images":
        assert np.any(serial._nl.i[:serial._nl.n_pairs] == serial._nl.j[:serial._nl.n_pairs])
    if name == "no pairs":
        assert serial._nl.n_pairs == 0
    if name == "several blocks":  # pairs reaching into a later block: the parallel build's cross gather
        nl = serial._nl
        assert np.any(nl.i[:nl.n_pairs] // DISC_BLOCK != nl.j[:nl.n_pairs] // DISC_BLOCK)
    st_s, st_p = serial.state(), parallel.state()
    for key in st_s:
        np.testing.assert_array_equal(st_s[key], st_p[key], err_msg=key)
    np.testing.assert_array_equal(serial._F, parallel._F)
    np.testing.assert_array_equal(serial._tq, parallel._tq)
