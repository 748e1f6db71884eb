"""Step kernels compiled for the features a scene uses (and for serial or parallel execution).

The kernel sources in contact.py and integrate.py test three feature flags, FRICTION, DAMPING and ENERGY,
next to their run-time arguments (``if FRICTION and has_friction``). numba freezes globals as
compile-time constants, so a build with a flag False has no code for that feature at all:

* friction=False: no tangential springs, tangential forces, torques or spin updates;
* damping=False: no normal/tangential dashpots, no Cundall local damping, no dashpot coefficients;
* energy=False: no energy counters (no dissipation increments, no boundary work, no M^n copy).

Three more compile-time flags are not features of the physics: SCATTER, set in serial builds, PREFETCH
(below), and SWITCHES (below). The general build (the three feature flags True, no prefetch, switches read at
run time) runs any scene and lets the run-time arguments decide; it is what Simulation.specialise = False
uses, and tests call its kernels directly. For a scene both can run, a specialised build does the same
arithmetic on the terms it keeps and the general build adds exact zeros for the others, so the results are
equal (tests/dem/test_kernels.py). Builds are made on first use and cached by numba on disk, in the folder
of this version of the engine's numba sources (cache.py: a change to any of those files gives a new folder,
so a stale inlined callee can never be loaded; the first build in a process deletes the folders of older
versions but the two most recently used), under a name that carries the feature tag and the same hash.

Which build a scene gets (Features.of_scene): friction, damping and the energy counters are compiled out
when the law or the run does not use them, and its run-time switches are frozen (``switches`` False,
contact.SWITCHES): has_friction and track are taken as the compiled friction and energy flags, so the step's
kernels, the contact law's vector loop above all, have no run-time tests left (measured: README, "Leave out
what a scene does not need"). The scene's build matches its law and track_energy by construction; a Features
with frozen switches given as Simulation.specialise is checked against them. Features.minimal gives the smallest build with run-time
switches.

``prefetch`` adds software prefetches to the pair loop (contact.PREFETCH, memory.py). They change no value,
only how early memory is fetched: scenes from PREFETCH_MIN_PARTICLES discs on get them (measured when they came
in: the step 14-15 % faster at 256000 discs, where the arrays are far beyond the caches; alike at 16000 and 64000;
1-7 % slower at 4000, where everything is in L2 and a prefetch is only one more instruction; since they reach 128
pairs ahead, RESULTS.md run T, the force pass 1.04 x at 4000 discs, 1.00 at 16000 and 0.99 at 64000;
pipeline/bench/ENGINE.md).

``parallel`` picks numba ``parallel=True`` for the kernels with ``prange`` loops (else those loops are
plain ranges: no parallel region is launched, which costs ~1 us with OpenMP and 100+ us with numba's
workqueue on a busy machine). Both do the same arithmetic in the same order (fixed blocks, block sums
combined in block order; a serial build scatters each pair's force into its discs as it goes, a parallel
one does the same per thread into that thread's discs, and sums in key order, from the stored pair forces,
the few discs that another thread's pairs reach: integrate._forces_kick_owned), so every disc's forces are
added in the same key order and results are bit-identical for any thread count, and for any split of the
blocks among the threads (balance.py moves it toward the faster ones).
"""
from __future__ import annotations

import types
from dataclasses import dataclass
from functools import lru_cache

from numba import njit

from . import contact, integrate
from .cache import SOURCES_HASH as _ENGINE_HASH, prune as _prune_cache

#: scenes of at least this many discs get the prefetching build (contact.PREFETCH; the measurement behind the
#: threshold: module docstring)
PREFETCH_MIN_PARTICLES = 32768


@dataclass(frozen=True)
class Features:
    """What a step-loop build contains (compile-time). The general build: friction, damping and energy True,
    prefetch False, switches True. A Simulation gets prefetch and frozen switches through of_scene (specialise =
    True, the default); a Features given as Simulation.specialise is used as it is (checked against the run)."""
    friction: bool = True  # tangential springs and spins
    damping: bool = True   # dashpots and local damping
    energy: bool = True    # energy bookkeeping
    parallel: bool = False  # numba parallel=True for the prange loops
    prefetch: bool = False  # software prefetch in the pair loop (large scenes; no effect on results)
    switches: bool = True  # read has_friction and track at run time (False: they are friction and energy)

    @classmethod
    def minimal(cls, law, *, track_energy: bool, parallel: bool) -> "Features":
        """The smallest build that runs ``law`` (a ContactLaw) exactly."""
        return cls(friction=law.friction > 0.0,
                   damping=law.normal_damping > 0.0 or law.tangential_damping > 0.0 or law.local_damping > 0.0,
                   energy=bool(track_energy), parallel=bool(parallel))

    @classmethod
    def of_scene(cls, law, *, track_energy: bool, parallel: bool, n_particles: int = 0) -> "Features":
        """The build a Simulation of ``n_particles`` discs uses for ``law``: minimal() with its switches frozen,
        prefetching from PREFETCH_MIN_PARTICLES discs on."""
        f = cls.minimal(law, track_energy=track_energy, parallel=parallel)
        return cls(f.friction, f.damping, f.energy, f.parallel, prefetch=n_particles >= PREFETCH_MIN_PARTICLES,
                   switches=False)

    def can_run(self, law) -> bool:
        """True if this build computes ``law`` exactly (it keeps every feature the law uses; with frozen
        switches, friction exactly when the law has it)."""
        need = Features.minimal(law, track_energy=False, parallel=self.parallel)
        if not self.switches and self.friction != need.friction:
            return False
        return (self.friction or not need.friction) and (self.damping or not need.damping)

    @classmethod
    def general(cls, *, parallel: bool) -> "Features":
        return cls(parallel=bool(parallel))

    @property
    def tag(self) -> str:
        """e.g. 'F1D0E1P0M0S0' (friction, damping, energy, parallel, memory prefetch, run-time switches)."""
        return "F%dD%dE%dP%dM%dS%d" % (self.friction, self.damping, self.energy, self.parallel, self.prefetch,
                                       self.switches)


@dataclass(frozen=True)
class Kernels:
    """One build: run_block (integrate._run_block), pair_forces, assemble (integrate._assemble: per-disc F, tq
    from the pair outputs), pair_damping. A serial build's pair_forces also sets F and tq (assemble would
    recompute the same values)."""
    features: Features
    run_block: object
    pair_forces: object
    assemble: object
    pair_damping: object


@lru_cache(maxsize=None)
def step_kernels(features: Features) -> Kernels:
    """The build for ``features`` (compiled lazily by numba on first call, cached on disk); one per process.
    The first call in a process also removes the cache folders of older versions of the sources (cache.prune)."""
    _prune_once()
    return build(features)


@lru_cache(maxsize=None)
def _prune_once() -> int:
    return _prune_cache()


def build(features: Features, *, cache: bool = True) -> Kernels:
    """A new build for ``features``; cache=False keeps it off numba's disk cache (so it can be inspected)."""
    # serial builds scatter forces in the pair loop; parallel ones too, each thread into its own discs only
    flags = {"FRICTION": features.friction, "DAMPING": features.damping, "ENERGY": features.energy,
             "SCATTER": not features.parallel, "PREFETCH": features.prefetch, "SWITCHES": features.switches}
    tag = f"{features.tag}_{_ENGINE_HASH}"
    g_contact = {**vars(contact), **flags}
    g_integrate = {**vars(integrate), **flags}

    def jit(source, globals_, has_prange=False):
        py = getattr(source, "py_func", source)
        f = types.FunctionType(py.__code__, globals_, py.__name__, py.__defaults__, py.__closure__)
        f.__qualname__ = f"{py.__qualname__}__{tag}"  # its own numba cache entry
        f.__doc__ = py.__doc__
        # error_model="numpy": a division by zero gives inf/nan (caught by the kick's non-finite check, with
        # a message) instead of a ZeroDivisionError traceback, and no zero test before each division
        return njit(cache=cache, parallel=features.parallel and has_prange, error_model="numpy")(f)

    # leaves first: a kernel's callees are looked up in its globals when numba compiles it
    for name in ("_gather_pairs", "_contact_law", "_add_pairs", "_store_listed", "_pair_range", "pair_scratch",
                 "_zero_forces", "_finalise_torques", "_block_pairs", "_store_sums", "_combine_blocks", "_set_blocks"):
        g_contact[name] = g_integrate[name] = jit(getattr(contact, name), g_contact)
    pair_forces_into = jit(contact._pair_forces_into, g_contact, True)
    g_contact["_pair_forces_into"] = pair_forces_into
    pair_forces = jit(contact._pair_forces, g_contact)  # allocates its scratch, then pair_forces_into
    pair_damping = jit(contact._pair_damping, g_contact, features.damping)  # without damping: no loop at all
    for name in ("_kick_particle", "_kick_fails", "_kick_failure", "_kick_range"):
        g_integrate[name] = jit(getattr(integrate, name), g_integrate)
    g_integrate["_drift_range"] = jit(integrate._drift_range, g_integrate)
    g_integrate["_wrap_range"] = jit(integrate._wrap_range, g_integrate)
    g_integrate["_gather_discs"] = jit(integrate._gather_discs, g_integrate)
    assemble = jit(integrate._assemble, g_integrate, True)
    g_integrate.update(pair_damping=pair_damping, drift=jit(integrate._drift, g_integrate, True),
                       max_displacement2_chunks=jit(integrate._max_displacement2, g_integrate, True))
    for name in ("_kick_some", "_damping_energy", "_finish_chunk"):
        g_integrate[name] = jit(getattr(integrate, name), g_integrate)
    # serial: they run at rebuilds and when the split moves (balance.py)
    for name in ("_owned_discs", "_first_partners"):
        g_integrate[name] = g_integrate[name[1:]] = jit(getattr(integrate, name), g_integrate)
    g_integrate["list_partition"] = jit(integrate._list_partition, g_integrate)
    fk = integrate._forces_kick_owned if features.parallel else integrate._forces_kick_scatter
    g_integrate["forces_kick"] = jit(fk, g_integrate, True)  # the blocks loop of a parallel build is a prange
    run_block = jit(integrate._run_block, g_integrate)
    return Kernels(features, run_block, pair_forces, assemble, pair_damping)
