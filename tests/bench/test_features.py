"""The specialisation table's pair-kernel timer (pipeline.bench.features): it must drive the kernel with the
engine's current arguments and leave the Simulation as it was."""
import numpy as np

from pipeline.bench.features import _time_pair_kernel
from pipeline.bench.scene import hex_scene
from pipeline.dem import ContactLaw, Simulation
from pipeline.dem.kernels import Features, step_kernels

LAW = ContactLaw(kn=2.5e8, kt=6.25e7, friction=0.5, normal_damping=0.1)


def test_pair_kernel_timer_runs_the_kernel_and_leaves_the_simulation_alone():
    pos, r, H = hex_scene(8, n_rows=8, seed=4, overlap=0.01)
    sim = Simulation(pos, r, H, density=2000.0, thickness=1.0, law=LAW, dt=1e-6)
    before = {k: np.array(v) for k, v in vars(sim).items() if isinstance(v, np.ndarray)}
    springs = sim._nl.spring.copy()
    seconds = _time_pair_kernel(sim, LAW, True, step_kernels(Features.general(parallel=False)), calls=2)
    assert np.isfinite(seconds) and seconds > 0.0
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(sim, k), v, err_msg=k)
    np.testing.assert_array_equal(sim._nl.spring, springs)
