"""stages/common.py: the equilibrium loop (compact) with and without the engine's energy counters."""
import numpy as np
import pytest

from pipeline.dem import ContactLaw, Simulation
from stages.common import compact
from tests.dem.helpers import KN, KT, RHO, THICK, random_gas


@pytest.mark.parametrize("track_energy", [True, False])
def test_compact_reaches_equilibrium_with_or_without_energy_counters(track_energy):
    """The kinetic test compares with the stored elastic energy, which measure() gives either way (without it a
    run with track_energy off never converged: README, integration.track_energy)."""
    pos, r, H = random_gas(60, seed=4)
    law = ContactLaw(KN, KT, 0.0, normal_damping=0.3, local_damping=0.7)
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-6, track_energy=track_energy)
    steps = compact(sim, 1e6, gain=5e-2, max_rate=50.0, stress_tol=0.02, unbalanced_tol=1e-2, kinetic_tol=1e-4,
                    check_every=500, max_steps=100_000, label="test", section="packing")
    m = sim.measure()
    assert steps < 100_000
    assert np.allclose(np.diag(m["stress"]), 1e6, rtol=0.02)
    assert m["kinetic_energy"] + m["rotational_kinetic_energy"] <= 1e-4 * (m["elastic_normal"] + m["elastic_tangential"])
