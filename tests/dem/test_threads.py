"""Thread-count independence: the parallel kernels use fixed chunks and fixed-order sums, and the serial
build's scatter adds each disc's forces in the parallel gather's order, so 1 and 2 numba threads give
bit-identical states (scene large enough for several disc blocks)."""
import numba
import numpy as np
import pytest

from pipeline.bench.scene import hex_scene
from pipeline.dem import CellControl, ContactLaw, Simulation
from pipeline.dem import simulation
from pipeline.dem.contact import DISC_BLOCK

from .helpers import KN, KT, RHO, THICK, assert_same_state


def _run(threads, friction=0.5):
    pos, r, H = hex_scene(40, n_rows=40, seed=3)  # 1600 discs, ~4800 pairs
    assert len(r) > DISC_BLOCK
    law = ContactLaw(kn=KN, kt=KT, friction=friction, normal_damping=0.1, local_damping=0.05)
    rng = np.random.default_rng(0)
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-6, skin=5e-5,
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
