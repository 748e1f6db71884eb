"""Kernel builds specialised to a scene (kernels.py) against the general build: same results on scenes
both can run, and the specialised build really lacks the code of the features it leaves out."""
import platform
import re
from functools import lru_cache

import numpy as np
import pytest

from pipeline.bench.scene import hex_scene
from pipeline.dem import CellControl, ContactLaw, Simulation
from pipeline.dem import contact, kernels
from pipeline.dem.kernels import Features, build, step_kernels

from .helpers import KN, KT, RHO, THICK, assert_same_state

LOADING = CellControl(mode=("stress", "strain"), strain_rate=(0.0, 20.0), target_stress=(1e6, 0.0),
                      servo_gain=1e-2, max_strain_rate=50.0)


def _scene(law, *, specialise, track_energy=True, steps=600):
    pos, r, H = hex_scene(16, n_rows=16, seed=5)  # 256 discs, ~770 pairs
    rng = np.random.default_rng(1)
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-6, skin=5e-5,
                     velocities=rng.normal(0, 0.5, (len(r), 2)), track_energy=track_energy)
    sim.specialise = specialise
    if steps:
        sim.run(steps, LOADING, record_every=200)
    return sim


FRICTIONLESS = ContactLaw(kn=KN, kt=KT, friction=0.0, normal_damping=0.1, local_damping=0.05)
UNDAMPED = ContactLaw(kn=KN, kt=KT, friction=0.5)
FULL = ContactLaw(kn=KN, kt=KT, friction=0.5, normal_damping=0.1, tangential_damping=0.05, local_damping=0.05)


class TestFeatures:
    def test_minimal_leaves_out_what_the_law_does_not_use(self):
        f = Features.minimal(FRICTIONLESS, track_energy=True, parallel=False)
        assert (f.friction, f.damping, f.energy) == (False, True, True)
        f = Features.minimal(UNDAMPED, track_energy=False, parallel=True)
        assert (f.friction, f.damping, f.energy, f.parallel) == (True, False, False, True)
        assert Features.minimal(FULL, track_energy=True, parallel=False) == Features.general(parallel=False)
        assert Features.minimal(ContactLaw(kn=KN, kt=0.0, friction=0.0), track_energy=False,
                                parallel=False).tag == "F0D0E0P0M0S1"

    def test_scene_build_freezes_its_switches(self):
        assert Features.of_scene(UNDAMPED, track_energy=False, parallel=False).tag == "F1D0E0P0M0S0"
        assert Features.of_scene(FULL, track_energy=True, parallel=True).tag == "F1D1E1P1M0S0"
        assert Features.minimal(FULL, track_energy=True, parallel=False).switches
        assert Features.general(parallel=False).switches and Features().switches

    def test_a_build_with_frozen_switches_that_differ_from_the_run_is_refused(self):
        pos, r, H = hex_scene(6, n_rows=6)
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=FRICTIONLESS, dt=1e-6, track_energy=True)
        sim.specialise = Features(switches=False)  # friction frozen on, the law has none
        with pytest.raises(ValueError, match="F1D1E1P0M0S0 build cannot run .*frozen friction switch"):
            sim.run(1, LOADING, record_every=1)
        sim.specialise = Features(damping=False, switches=False)
        with pytest.raises(ValueError, match="lacks a feature the law uses"):
            sim.run(1, LOADING, record_every=1)
        sim.specialise = Features(friction=False, energy=False, switches=False)
        with pytest.raises(ValueError, match="energy switch frozen to False, but track_energy is True"):
            sim.run(1, LOADING, record_every=1)
        sim.track_energy = False
        sim.run(1, LOADING, record_every=1)
        assert sim.features().tag == "F0D1E0P0M0S0"

    def test_a_build_that_lacks_a_feature_the_law_uses_is_refused(self):
        assert Features(friction=False).can_run(FRICTIONLESS) and not Features(friction=False).can_run(FULL)
        assert not Features(damping=False).can_run(FRICTIONLESS) and Features(damping=False).can_run(UNDAMPED)
        pos, r, H = hex_scene(6, n_rows=6)
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=FULL, dt=1e-6)
        sim.specialise = Features(friction=False)
        with pytest.raises(ValueError, match="F0D1E1P0M0S1 build cannot run .*lacks a feature"):
            sim.run(1, LOADING, record_every=1)

    def test_simulation_uses_the_scene_build_unless_told_not_to(self):
        pos, r, H = hex_scene(6, n_rows=6)
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=UNDAMPED, dt=1e-6)
        assert not sim.features().damping
        sim.specialise = False
        assert sim.features() == Features.general(parallel=False)

    def test_large_scenes_get_the_prefetching_build(self, monkeypatch):
        big = kernels.PREFETCH_MIN_PARTICLES
        assert not Features.of_scene(FULL, track_energy=True, parallel=False, n_particles=big - 1).prefetch
        assert Features.of_scene(FULL, track_energy=True, parallel=True, n_particles=big).prefetch
        assert not Features.minimal(FULL, track_energy=True, parallel=False).prefetch  # a hint, not a feature
        pos, r, H = hex_scene(6, n_rows=6)
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=FULL, dt=1e-6)
        assert not sim.features().prefetch
        monkeypatch.setattr(kernels, "PREFETCH_MIN_PARTICLES", sim.n_particles)
        assert sim.features().prefetch and sim.features().tag == "F1D1E1P0M1S0"

    def test_builds_are_made_once(self):
        f = Features(friction=False, damping=True, energy=True)
        assert step_kernels(f) is step_kernels(Features(friction=False, damping=True, energy=True))


class TestSpecialisedEqualsGeneral:
    @pytest.mark.parametrize("law,track", [(FRICTIONLESS, True), (UNDAMPED, True), (FULL, False),
                                           (ContactLaw(kn=KN, kt=0.0, friction=0.0), False)],
                             ids=["frictionless", "undamped", "no-energy", "bare"])
    def test_same_state_and_measures(self, law, track):
        smallest = Features.minimal(law, track_energy=track, parallel=False)
        spec = _scene(law, specialise=smallest, track_energy=track)
        gen = _scene(law, specialise=False, track_energy=track)
        assert spec.features() == smallest != gen.features()
        assert_same_state(spec, gen)

    @pytest.mark.parametrize("law,track", [(FRICTIONLESS, True), (UNDAMPED, False), (FULL, True)],
                             ids=["frictionless", "undamped-no-energy", "full"])
    def test_frozen_switches_give_the_same_results(self, law, track):
        scene = _scene(law, specialise=True, track_energy=track)
        assert not scene.features().switches
        assert_same_state(scene, _scene(law, specialise=False, track_energy=track))

    def test_pair_chunk_size_changes_nothing(self):
        """Chunks of 7 pairs (block ranges split mid-way, many partial chunks) against the default."""
        sims = []
        for chunk in (contact.PAIR_CHUNK, 7):
            sim = _scene(FULL, specialise=False, steps=0)
            sim._pair_scratch = np.empty((1, contact.N_SCRATCH, chunk))
            sim.run(600, LOADING, record_every=200)
            assert sim._pair_scratch.shape[2] == chunk
            sims.append(sim)
        assert_same_state(*sims)

    def test_prefetching_build_gives_the_same_results(self):
        assert_same_state(_scene(FULL, specialise=Features(prefetch=True)), _scene(FULL, specialise=Features()))

    @pytest.mark.parametrize("parallel", [False, True], ids=["serial", "parallel"])
    def test_prefetching_pair_forces_are_the_same(self, parallel):
        """Every output of one force evaluation, in the serial (scatter) and the parallel (assemble) build."""
        sim = _scene(FULL, specialise=True, steps=300)
        n = sim._nl.n_pairs
        outs = []
        for prefetch in (False, True):
            k = step_kernels(Features(parallel=parallel, prefetch=prefetch))
            sim.kernels = lambda: k
            for a in (sim._F, sim._tq, sim._fpair, sim._tcp, sim._delta, sim._fn):
                a[:] = np.nan  # every output must be written again by this build
            sim._inc[:] = 2
            M = sim._static_forces_now()
            outs.append([M.copy(), sim._F.copy(), sim._tq.copy()] +
                        [a[:n].copy() for a in (sim._fpair, sim._tcp, sim._delta, sim._fn, sim._inc)])
        assert np.all(outs[0][-1] <= 1) and np.isfinite(outs[0][1]).all()
        for a, b in zip(*outs):
            np.testing.assert_array_equal(a, b)

    def test_same_across_a_law_change(self):
        """Consolidation's switch from the compaction law to the loading law changes the scene's build."""
        sims = []
        for specialise in (True, False):
            sim = _scene(FRICTIONLESS, specialise=specialise, steps=300)
            sim.set_law(FULL)
            sim.run(300, LOADING, record_every=150)
            sim.set_law(FRICTIONLESS)  # springs dropped, their energy booked as friction
            sim.run(200, LOADING, record_every=200)
            sims.append(sim)
        assert_same_state(*sims)

    def test_frictionless_energy_balance_still_closes(self):
        sim = _scene(FRICTIONLESS, specialise=True, steps=0)
        res0, stored0, _ = sim._energy_residual()
        sim.run(600, LOADING, record_every=200)
        res, stored, _ = sim._energy_residual()
        m = sim.measure()
        assert m["friction_dissipation"] == 0.0 and m["elastic_tangential"] == 0.0
        assert m["viscous_dissipation_normal"] > 0.0 and m["local_damping_dissipation"] > 0.0
        # W = dE + D over the run to 1 % of the energy exchanged (this scene starts violently: random
        # velocities of 0.5 m/s; the leapfrog's O(dt^2) end terms are ~0.2 %); each dissipation is > 5 %
        exchanged = abs(stored - stored0) + abs(m["boundary_work"])
        assert abs(res - res0) < 1e-2 * exchanged, (res - res0, exchanged)
        assert min(m["viscous_dissipation_normal"], m["local_damping_dissipation"]) > 0.05 * exchanged



#: the pair kernel's native functions (the compiler inlines some of them into _pair_range)
_PAIR_KERNEL = ("_pair_range", "_gather_pairs", "_contact_law", "_add_pairs")


def _pair_kernel_text(asm):
    """Machine code of the pair kernel: every native function of _PAIR_KERNEL found in the assembly."""
    bodies = [m.group(1) for text in asm.values()
              for m in re.finditer(r"^_ZN8pipeline3dem\S*(?:%s)\S*:\n(.*?)^\.Lfunc_end" % "|".join(_PAIR_KERNEL),
                                   text, re.M | re.S)]
    assert bodies, "no native pair kernel in the assembly"
    return "\n".join(bodies)


@lru_cache(maxsize=None)
def _pair_forces_code(features):
    """Machine code of a fresh build's pair_forces (_pair_kernel_text), compiled on a 36-disc scene with the full
    law; kept per features, since several tests compare the same builds (each compile takes seconds)."""
    pos, r, H = hex_scene(6, n_rows=6)
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=FULL, dt=1e-6)
    k = build(features, cache=False)  # cached code cannot be inspected
    sim.kernels = lambda: k
    sim._static_forces_now()  # compiles k.pair_forces on the scene's arguments
    return _pair_kernel_text(k.pair_forces.inspect_asm())


class TestCodeIsLeftOut:
    """The left-out features have no code: their outputs are never written, and the machine code is smaller."""

    def test_frictionless_build_never_writes_torques(self):
        pos, r, H = hex_scene(8, n_rows=8)
        for specialise, untouched in ((True, True), (False, False)):
            sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=FRICTIONLESS, dt=1e-6)
            sim.specialise = specialise
            sim._tcp[:] = 7.0  # sentinel: only a build with friction code stores n x f of a contact
            sim.run(1, LOADING, record_every=1)  # open pairs get a zero torque term; touching ones n x f
            touching = sim._inc[:sim._nl.n_pairs] == 1
            assert touching.sum() > 50
            assert np.all(sim._tcp[:sim._nl.n_pairs][touching] == 7.0) == untouched

    def test_undamped_build_never_sets_dashpot_coefficients(self):
        pos, r, H = hex_scene(8, n_rows=8)
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=UNDAMPED, dt=1e-6)
        sim._cdamp[:] = 7.0
        sim.set_law(UNDAMPED)  # recomputes the coefficients with the scene's build
        assert np.all(sim._cdamp == 7.0)
        sim.specialise = False
        sim.set_law(UNDAMPED)
        assert np.all(sim._cdamp[:sim._nl.n_pairs] == 0.0)

    # the native code of the contact law (_PAIR_KERNEL) is smaller without each feature
    @pytest.mark.parametrize("off,most", [("friction", 0.95), ("damping", 1.0), ("energy", 1.0)])
    def test_smaller_machine_code(self, off, most):
        sizes = {f.tag: len(_pair_forces_code(f).splitlines()) for f in (Features(), Features(**{off: False}))}
        general, spec = sizes.values()
        assert spec < most * general, sizes


    @pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86 mnemonics")
    def test_only_the_prefetching_build_has_prefetches(self):
        counts = {prefetch: _pair_forces_code(Features(prefetch=prefetch)).count("prefetch")
                  for prefetch in (False, True)}
        # 6 prefetches in the source (4 in contact._gather_pairs, 2 in _add_pairs: full law, serial build); the
        # compiler may copy some
        assert counts[False] == 0 and counts[True] >= 6, counts

    @pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86 mnemonics")
    @pytest.mark.parametrize("features", [Features(), Features(parallel=True), Features(friction=False),
                                          Features(energy=False, switches=False)],
                             ids=lambda f: f.tag)
    def test_the_contact_law_is_vector_code(self, features):
        """contact._contact_law's loop must become packed instructions (one more array in it measured scalar
        code: the vectoriser gives up when it has too many arrays to check for overlap)."""
        pos, r, H = hex_scene(6, n_rows=6)
        law = FULL if features.friction else FRICTIONLESS
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-6, track_energy=features.energy)
        k = build(features, cache=False)
        sim.kernels = lambda: k
        sim.run(2, LOADING, record_every=2)  # compiles k.run_block: the step loop's copy of the kernel
        text = _pair_kernel_text(k.run_block.inspect_asm())
        assert re.search(r"\bv?sqrtpd\b", text) and re.search(r"\bv?divpd\b", text)
