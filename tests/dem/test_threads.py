"""Thread-count independence: the parallel kernels use fixed chunks and fixed-order sums, and both builds add
each disc's forces in key order (the serial build scatters them in its pair pass; in the parallel build each
thread scatters its own pairs into its own discs, and gathers in key order the discs that other threads' pairs
reach), so 1, 2 or more numba threads give bit-identical states (scenes large enough for several disc
blocks)."""
import contextlib
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

from pipeline.bench.scene import hex_scene
from pipeline.dem import CellControl, ContactLaw, InstabilityError, Simulation
from pipeline.dem import simulation
from pipeline.dem import balance, integrate
from pipeline.dem.contact import DISC_BLOCK, NO_PAIR, _set_blocks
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
    monkeypatch.setattr(simulation, "MIN_PARTICLES_PER_THREAD", 1)  # really use 2 threads on this small scene
    one, two = _run(1, friction), _run(2, friction)
    assert two.features().parallel and not one.features().parallel
    assert one.features().friction == (friction > 0)
    assert_same_state(one, two)


def _digest(sim):
    """sha256 of a Simulation's state and measures, array by array in name order (dtype, shape and bytes)."""
    h = hashlib.sha256()
    for part in (sim.state(), sim.measure()):
        for k in sorted(part):
            a = np.ascontiguousarray(part[k])
            h.update(f"{k} {a.dtype.str} {a.shape}".encode())
            h.update(a.tobytes())
    return h.hexdigest()


# run in a process of its own on numba's workqueue layer: that layer need not run set t on thread t, so the split
# stays equal there (balance.balances), and the results must still be the serial build's
_WORKQUEUE_RUN = """
import json, numba
from pipeline.dem import balance, simulation
from tests.dem import test_threads as T
simulation.MIN_PARTICLES_PER_THREAD = 1
one, two = T._run(1), T._run(2)
print(json.dumps({"layer": numba.threading_layer(), "balances": balance.balances(), "parallel": two.features().parallel,
                  "moves": two.split_moves, "one": T._digest(one), "two": T._digest(two)}))
"""


def test_workqueue_layer_bit_identical_to_this_process():
    """numba's workqueue threading layer (the fallback where OpenMP is missing) gives the serial build's results at 1
    and 2 threads, bit for bit, and the serial result of this process, whichever layer it runs: the thread count and
    the layer change who adds what, never the order. The parallel build's split does not move there."""
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "NUMBA_THREADING_LAYER": "workqueue", "NUMBA_NUM_THREADS": "2"}
    proc = subprocess.run([sys.executable, "-c", _WORKQUEUE_RUN], cwd=root, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["layer"] == "workqueue" and got["parallel"]
    assert not got["balances"] and got["moves"] == 0
    here = _digest(_run(1))
    assert got["one"] == here
    assert got["two"] == here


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
def test_serial_scatter_equals_parallel_one_set(name):
    """The serial build scatters each pair's force as it goes and kicks per block; the parallel build's kernels,
    run with one set of blocks (nothing deferred; test_more_sets_than_threads_bit_identical runs more), do the
    same and give bit-identical states."""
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
    if name == "several blocks":  # pairs reaching into a later block
        nl = serial._nl
        assert np.any(nl.i[:nl.n_pairs] // DISC_BLOCK != nl.j[:nl.n_pairs] // DISC_BLOCK)
    st_s, st_p = serial.state(), parallel.state()
    for key in st_s:
        np.testing.assert_array_equal(st_s[key], st_p[key], err_msg=key)
    np.testing.assert_array_equal(serial._F, parallel._F)
    np.testing.assert_array_equal(serial._tq, parallel._tq)


def _shuffled_scene(seed=5):
    """4096 jittered hex discs (4 blocks) numbered at random: pairs join any two blocks, so a disc can be reached
    from several earlier threads' blocks and most chunks hold discs that wait for the gather."""
    pos, r, H = hex_scene(64, n_rows=64, seed=seed)
    order = np.random.default_rng(seed).permutation(len(r))
    return pos[order], r[order], H


@pytest.mark.parametrize("name", ["several blocks", "self images", "numbered at random"])
def test_assemble_equals_the_serial_scatter(name):
    """A parallel build's one-off force evaluation (pair_forces, then assemble, which gathers every disc's CSR row
    in key order) sets F and tq bit for bit as the serial build's scatter does, on stepped scenes whose pairs
    join different blocks (springs and velocities nonzero)."""
    if name == "numbered at random":
        pos, r, H = _shuffled_scene()
        skin = 5e-5
    else:
        pos, r, H, skin = _scene(name)
    law = ContactLaw(kn=KN, kt=KT, friction=0.5, normal_damping=0.1, tangential_damping=0.1, local_damping=0.05)
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-7, skin=skin,
                     velocities=np.random.default_rng(0).normal(0, 0.5, (len(r), 2)))
    sim.run(300, CellControl(mode=("stress", "strain"), strain_rate=(0.0, 20.0), target_stress=(1e5, 0.0),
                             servo_gain=1e-2, max_strain_rate=50.0), record_every=300)
    nl = sim._nl
    if name == "self images":  # a disc pressing on its own image (i == j: both of its CSR entries are its own)
        assert np.any(nl.i[:nl.n_pairs] == nl.j[:nl.n_pairs]) and np.any(sim._inc[:nl.n_pairs] == 1)
    else:
        assert np.any(nl.spring[:nl.n_pairs] != 0.0)
    outs = []
    for parallel in (False, True):
        k = step_kernels(Features(parallel=parallel))
        sim.kernels = lambda k=k: k
        sim._F[:] = np.nan  # every disc's force and torque must be written again by this build
        sim._tq[:] = np.nan
        M = sim._static_forces_now()
        outs.append((M.copy(), sim._F.copy(), sim._tq.copy()))
    assert k.features.parallel and np.isfinite(outs[1][1]).all()
    assert np.any(outs[1][1] != 0.0) or name == "self images"  # there a self pair's -f and +f cancel
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a, b)


def _equal_split(sets, n_blocks):
    return np.array([_set_blocks(t, sets, n_blocks)[0] for t in range(sets)] + [n_blocks], np.int64)


# splits of the shuffled scene's 4 blocks: equal ones for 1 - 4 sets, and uneven ones, as balance.rebalance makes
_SPLITS = {"1 set": [0, 4], "2 sets": [0, 2, 4], "3 sets": [0, 2, 3, 4], "4 sets": [0, 1, 2, 3, 4],
           "2 sets, 1 + 3": [0, 1, 4], "2 sets, 3 + 1": [0, 3, 4], "3 sets, 1 + 1 + 2": [0, 1, 2, 4],
           "3 sets, one empty": [0, 2, 2, 4]}


def _partition_by_brute_force(nl, n, bounds):
    """(deferred discs, needed pairs) of integrate._owned_discs, from the pair list alone: a disc of set t is
    deferred iff a pair reaching it has its first disc below the set's first disc."""
    m = nl.n_pairs
    pi, pj = nl.i[:m].astype(np.int64), nl.j[:m].astype(np.int64)
    lo_of_disc = np.empty(n, np.int64)
    for c0, c1 in zip(bounds[:-1], bounds[1:]):
        lo_of_disc[c0 * DISC_BLOCK:min(n, c1 * DISC_BLOCK)] = c0 * DISC_BLOCK
    deferred = np.zeros(n, bool)
    np.logical_or.at(deferred, pj, pi < lo_of_disc[pj])  # (a pair's first disc i lies in its own set)
    return np.flatnonzero(deferred), deferred[pi] | deferred[pj], lo_of_disc, pi, pj


def _owned_arrays(sim):
    """dstart, dlist, pneed (all NO_PAIR, as the step loop starts it), the zeroed marks and each disc's first
    partner (integrate._first_partners) for _owned_discs."""
    nl, n, cap = sim._nl, sim.n_particles, len(sim._nl.i)
    first = np.full(n, -1, np.int64)
    integrate._first_partners(nl.i, nl.csr_start, nl.csr_ent, first)
    return (np.full(-(-n // DISC_BLOCK) + 1, -1), np.full(n, -1), np.full(cap + 1, NO_PAIR, np.int64),
            np.zeros(-(-cap // 8) * 8, np.uint8), first)


def _owned_by_python(sim, bounds, arrays=None):
    nl = sim._nl
    dstart, dlist, pneed, mark, first = _owned_arrays(sim) if arrays is None else arrays
    integrate._owned_discs(nl.n_pairs, nl.csr_start, nl.csr_ent, first, np.asarray(bounds, np.int64), dstart, dlist,
                           pneed, mark)
    assert not mark.any()  # the marks are left as they came: zeros
    return dstart, dlist[:dstart[-1]], pneed


class TestOwnedDiscs:
    """integrate._owned_discs: which discs of each thread wait for the gather, and which pair forces it reads."""

    @pytest.mark.parametrize("split", ["2 sets", "4 sets", "2 sets, 1 + 3"])
    def test_compiled_equals_python(self, split):
        """The build's compiled _owned_discs (as the step loop calls it) writes what its source computes, the
        last entry of dstart included."""
        pos, r, H = _shuffled_scene()
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=ContactLaw(kn=KN, kt=KT, friction=0.5),
                         dt=1e-7, skin=5e-5)
        nl = sim._nl
        build = step_kernels(Features(parallel=True)).run_block.py_func.__globals__
        dstart, dlist, pneed, mark, first = _owned_arrays(sim)
        first[:] = -1
        build["first_partners"](nl.i, nl.csr_start, nl.csr_ent, first)
        build["owned_discs"](nl.n_pairs, nl.csr_start, nl.csr_ent, first, np.array(_SPLITS[split], np.int64), dstart,
                             dlist, pneed, mark)
        want = _owned_by_python(sim, _SPLITS[split])
        np.testing.assert_array_equal(dstart, want[0])
        np.testing.assert_array_equal(dlist[:dstart[-1]], want[1])
        np.testing.assert_array_equal(pneed, want[2])
        assert dstart[-1] > 0 and not mark.any()

    @pytest.mark.parametrize("split", list(_SPLITS))
    def test_partition_matches_brute_force(self, split):
        pos, r, H = _shuffled_scene()
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=ContactLaw(kn=KN, kt=KT, friction=0.5),
                         dt=1e-7, skin=5e-5)
        nl, n = sim._nl, len(r)
        n_blocks = -(-n // DISC_BLOCK)
        bounds = _SPLITS[split]
        dstart, dlist, pneed = _owned_by_python(sim, bounds)
        want, need, lo_of_disc, pi, pj = _partition_by_brute_force(nl, n, bounds)
        np.testing.assert_array_equal(dlist, want)
        # the needed pairs in ascending order, then NO_PAIR to the end (the pair pass walks the list)
        listed = np.flatnonzero(need)
        np.testing.assert_array_equal(pneed[:len(listed)], listed)
        assert np.all(pneed[len(listed):] == NO_PAIR) and len(pneed) > len(listed)
        for c in range(n_blocks):  # each chunk's slice holds its own deferred discs
            got = dlist[dstart[c]:dstart[c + 1]]
            assert np.all(got // DISC_BLOCK == c)
        assert (len(want) == 0) == (len(bounds) == 2)
        # the race-freedom property: every pair of a disc that is not deferred is computed by that disc's own set
        ok = np.ones(n, bool)
        ok[want] = False
        for a in (pi, pj):
            sel = ok[a]
            assert np.all(pi[sel] >= lo_of_disc[a[sel]])

    def test_a_new_split_rewrites_the_last(self):
        """The step loop re-partitions in place when the split moves: from a split with many deferred discs to
        one with fewer and back, each result equals a fresh partition (pneed's stale tail is NO_PAIR again)."""
        pos, r, H = _shuffled_scene()
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=ContactLaw(kn=KN, kt=KT, friction=0.5),
                         dt=1e-7, skin=5e-5)
        arrays = _owned_arrays(sim)
        for split in ("4 sets", "2 sets, 3 + 1", "3 sets, 1 + 1 + 2", "1 set"):
            got = _owned_by_python(sim, _SPLITS[split], arrays)
            for a, b in zip(got, _owned_by_python(sim, _SPLITS[split])):
                np.testing.assert_array_equal(a, b, err_msg=split)


_SHUFFLED_CONTROL = CellControl(mode=("stress", "strain"), strain_rate=(0.0, 20.0), target_stress=(1e5, 0.0),
                                servo_gain=1e-2, max_strain_rate=50.0)


def _stepped_shuffled(law, used, specialise=True, split=None, rates=None):
    """The shuffled scene after 500 steps with ``used`` sets of blocks (1: the serial build; the caller replaces
    simulation._numba_threads, so any count runs on the threads numba has) and the build choice ``specialise``;
    split: the blocks of each set (bounds), held fixed; rates: the sets' cycles per unit of work to start the
    balance from, with the split free to move (neither: the equal split, free to move)."""
    pos, r, H = _shuffled_scene()
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-7, skin=2e-5,
                     velocities=np.random.default_rng(0).normal(0, 1.0, (len(r), 2)))
    sim.specialise = specialise
    sim._threads_used = lambda: used
    if split is not None:
        sim._split = (np.array(split, np.int64), np.zeros(used))
        sim.balance_threads = False
    if rates is not None:
        sim._split = (sim._split_of(used)[0], np.array(rates, np.float64))
    sim.run(500, _SHUFFLED_CONTROL, record_every=250)
    return sim


def _assert_same_forces(a, b):
    assert_same_state(a, b)
    np.testing.assert_array_equal(a._F, b._F)
    np.testing.assert_array_equal(a._tq, b._tq)


@pytest.mark.parametrize("sets", [2, 3, 4])
def test_more_sets_than_threads_bit_identical(monkeypatch, sets):
    """A parallel build run with 2, 3 or 4 sets of blocks (as many threads would use, whatever numba has) on the
    shuffled scene, where discs wait for pairs of several earlier sets, equals the serial build bit for bit, its
    split of the blocks free to move after each step (Simulation.balance_threads)."""
    law = ContactLaw(kn=KN, kt=KT, friction=0.5, normal_damping=0.1, tangential_damping=0.1, local_damping=0.05)
    monkeypatch.setattr(simulation, "_numba_threads", lambda t: contextlib.nullcontext())
    serial, parallel = (_stepped_shuffled(law, used) for used in (1, sets))
    assert not serial.features().parallel and parallel.features().parallel
    assert parallel._pair_scratch.shape[0] == sets
    if balance.HAS_CYCLES:  # the run timed its sets, so the split was free to move (test_balance.py)
        assert np.all(parallel._split[1] > 0.0)
    _assert_same_forces(serial, parallel)


@pytest.mark.parametrize("split", ["2 sets, 1 + 3", "2 sets, 3 + 1", "3 sets, 1 + 1 + 2", "3 sets, one empty"])
def test_uneven_splits_bit_identical(monkeypatch, split):
    """A parallel build whose blocks are split unevenly among its sets (as balance.rebalance leaves them; held
    fixed here) equals the serial build bit for bit on the shuffled scene."""
    law = ContactLaw(kn=KN, kt=KT, friction=0.5, normal_damping=0.1, tangential_damping=0.1, local_damping=0.05)
    monkeypatch.setattr(simulation, "_numba_threads", lambda t: contextlib.nullcontext())
    bounds = np.array(_SPLITS[split], np.int64)
    serial = _stepped_shuffled(law, 1)
    parallel = _stepped_shuffled(law, len(bounds) - 1, split=bounds)
    np.testing.assert_array_equal(parallel._split[0], bounds)  # held: the run did not move it
    _assert_same_forces(serial, parallel)


@pytest.mark.skipif(not balance.HAS_CYCLES, reason="no cycle counter here: the split never moves")
@pytest.mark.parametrize("rates, moves", [([1.0, 1e6], 3), ([1.0, 1.0, 1e6], 1)], ids=["2 sets", "3 sets"])
def test_a_moving_split_bit_identical(monkeypatch, rates, moves):
    """The split moving in the middle of a run leaves the results as they were. Started from rates that call the
    last set a million times slower than the others, the balance moves the split on the first step (2 sets: to 3 + 1
    blocks; the shuffled scene's low blocks hold most pairs, since a pair's first disc is its lower one) and, with
    2 sets, back to 1 + 3 as the measured rates take over (at most 2 x a step; it took 2 moves there, tried); the run
    equals the serial build bit for bit."""
    law = ContactLaw(kn=KN, kt=KT, friction=0.5, normal_damping=0.1, tangential_damping=0.1, local_damping=0.05)
    monkeypatch.setattr(simulation, "_numba_threads", lambda t: contextlib.nullcontext())
    monkeypatch.setattr(simulation, "balances", lambda: True)  # whichever threading layer numba has picked
    serial = _stepped_shuffled(law, 1)
    parallel = _stepped_shuffled(law, len(rates), rates=rates)
    assert parallel.split_moves >= moves
    _assert_same_forces(serial, parallel)


def test_the_split_carries_over_and_a_bad_one_is_replaced():
    """Simulation._split_of: the split a block of steps left is the next block's; one for another number of sets,
    or not a split of the scene's blocks (wrong ends, decreasing, another dtype or rate length), gives way to the
    equal split with no rates."""
    pos, r, H = _shuffled_scene()  # 4096 discs: 4 blocks
    sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=ContactLaw(kn=KN, kt=KT, friction=0.5),
                     dt=1e-7, skin=5e-5)
    bounds, rate = sim._split_of(2)
    np.testing.assert_array_equal(bounds, [0, 2, 4])
    assert rate.shape == (2,) and not rate.any()
    sim._split = (np.array([0, 1, 4], np.int64), np.array([5.0, 6.0]))
    bounds, rate = sim._split_of(2)
    np.testing.assert_array_equal(bounds, [0, 1, 4])
    np.testing.assert_array_equal(rate, [5.0, 6.0])
    for bad in [(np.array([0, 1, 4], np.int64), np.zeros(3)), (np.array([0.0, 1.0, 4.0]), np.zeros(2)),
                (np.array([0, 3, 2], np.int64), np.zeros(2)), (np.array([0, 1, 3], np.int64), np.zeros(2)),
                (np.array([1, 2, 4], np.int64), np.zeros(2))]:
        sim._split = bad
        bounds, rate = sim._split_of(2)
        np.testing.assert_array_equal(bounds, [0, 2, 4])
        assert bounds.dtype == np.int64 and rate.shape == (2,) and not rate.any()
    np.testing.assert_array_equal(sim._split_of(3)[0], _equal_split(3, 4))  # another number of sets


@pytest.mark.parametrize("sets", [1, 3])
def test_prefetch_across_blocks_bit_identical(monkeypatch, sets):
    """The prefetching build looks 128 pairs ahead past the end of each block, of each set's range and of the
    list's live pairs, up to its capacity (contact._gather_pairs, _add_pairs): on the shuffled scene (4 blocks),
    serial and with 3 sets, it equals the plain serial build bit for bit."""
    law = ContactLaw(kn=KN, kt=KT, friction=0.5, normal_damping=0.1, local_damping=0.05)
    monkeypatch.setattr(simulation, "_numba_threads", lambda t: contextlib.nullcontext())
    plain = _stepped_shuffled(law, 1, Features(prefetch=False))
    prefetching = _stepped_shuffled(law, sets, Features(prefetch=True))
    for sim, prefetch, used in ((plain, False, 1), (prefetching, True, sets)):
        f = sim.features()
        assert f.prefetch == prefetch and f.parallel == (used > 1)
        assert sim._nl.capacity > sim._nl.n_pairs + 128  # the lookahead reaches past the live pairs
    _assert_same_forces(plain, prefetching)


@pytest.mark.parametrize("sets", [2, 3, 4])
@pytest.mark.parametrize("where", ["deferred", "own disc of a mixed chunk", "both"])
def test_kick_failure_in_a_mixed_chunk_reported_as_serial(monkeypatch, sets, where):
    """A disc that would jump (a huge spin) in a chunk holding deferred discs stops the run with the serial
    build's step, cause and particle (the first failing disc of the chunk), whichever of its discs fails."""
    pos, r, H = _shuffled_scene()
    law = ContactLaw(kn=KN, kt=KT, friction=0.5, normal_damping=0.1, local_damping=0.05)
    control = CellControl(mode=("strain", "strain"), strain_rate=(0.0, 0.0))
    monkeypatch.setattr(simulation, "_numba_threads", lambda t: contextlib.nullcontext())
    probe = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-7, skin=5e-5)
    dstart, dlist, _ = _owned_by_python(probe, _equal_split(sets, 4))
    c = next(c for c in range(len(dstart) - 1) if dstart[c + 1] > dstart[c])  # the first mixed chunk
    deferred = dlist[dstart[c]:dstart[c + 1]]
    own = np.setdiff1d(np.arange(c * DISC_BLOCK, min(len(r), (c + 1) * DISC_BLOCK)), deferred)
    spun = {"deferred": [deferred[-1]], "own disc of a mixed chunk": [own[-1]], "both": [deferred[-1], own[-1]]}
    errors = []
    for used in (1, sets):
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=law, dt=1e-7, skin=5e-5)
        sim._threads_used = lambda used=used: used
        sim._w[spun[where]] = 1e9  # rad/s: the rim moves metres in a step
        with pytest.raises(InstabilityError) as err:
            sim.run(5, control, record_every=5)
        errors.append((err.value.step, err.value.cause, err.value.particle))
    assert errors[0] == errors[1]
    assert errors[0][1] == "jump" and errors[0][2] == min(spun[where])
