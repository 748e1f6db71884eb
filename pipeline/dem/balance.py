"""The split of a parallel build's disc blocks among its threads, moved toward the threads that run faster.

A parallel build gives each thread (scratch set) one contiguous range of disc blocks (integrate._forces_kick_owned),
and a step waits for the slowest. On a shared machine the two cores are rarely equally fast: something outside
the guest (other tenants, presumably) slows one more than the other, for a few to a few thousand steps (RESULTS.md
run U: the force pass called alone at 64000 discs on two threads with the equal split, the slower thread took a
median 7 - 20 % more than the two threads' mean in three runs of 2000 - 4000 calls, 22 - 29 % more one call in ten;
the faster thread changed every few hundred calls in two runs and never in the third; the log of the two threads'
ratio correlated 0.8 with the next call's and 0.6 with the one 16 calls on). So each set's time in the force pass
is read from the CPU's cycle counter, and the blocks are split anew so that the sets' predicted times are equal.

A set's rate is a core's speed only if set t runs on the same thread every step: numba's OpenMP layer gives
iteration t of a prange over the sets to thread t (a static schedule); its workqueue and TBB layers need not, so
Simulation balances on the OpenMP layer only (``balances()``).

Results never depend on the split: every disc's forces are added in key order from 0.0 whichever thread adds them,
and all sums run in block order (tests/dem/test_threads.py runs arbitrary splits). Only the time does.

The model: set t costs rate_t cycles per unit of work, one unit per listed pair and one per disc of its blocks (the
pair law dominates; the discs keep an empty block from costing nothing). rate_t is an exponential average over the
steps (weight BALANCE_WEIGHT on the newest), and the split moves only when it predicts the slowest set at least
BALANCE_MIN_GAIN faster, since a move costs a new partition of the deferred discs (integrate._owned_discs:
38 - 54 us at 64000 discs, 1/30 - 1/55 of a two-thread step of 1.2 - 2.1 ms).
The counter is the x86-64 time-stamp counter (a constant rate on current CPUs); on other machines cycles() is 0
and the split stays equal (contact._set_blocks).
"""
import platform

import numpy as np
from llvmlite import ir
from numba import njit
from numba.core import types
from numba.extending import intrinsic

#: the cycle counter is read on these machines only (LLVM's readcyclecounter elsewhere may read a register that
#: traps in user mode, e.g. AArch64's PMCCNTR_EL0)
HAS_CYCLES = platform.machine().lower() in ("x86_64", "amd64")
#: weight of the newest step in each set's average rate (in a prototype, 0.3 gained more than 0.1 or 0.5: RESULTS.md
#: run U)
BALANCE_WEIGHT = 0.3
#: move the split only if the slowest set's predicted time falls by at least this share
BALANCE_MIN_GAIN = 0.02


@intrinsic
def cycles(typingctx):
    """The CPU's time-stamp counter (int64 cycles, arbitrary origin) on x86-64; 0 elsewhere (HAS_CYCLES)."""
    def codegen(context, builder, sig, args):
        if not HAS_CYCLES:
            return ir.Constant(ir.IntType(64), 0)
        fn = builder.module.declare_intrinsic("llvm.readcyclecounter", fnty=ir.FunctionType(ir.IntType(64), []))
        return builder.call(fn, [])
    return types.int64(), codegen


@njit(cache=True)
def equal_split(bounds, n_blocks):
    """bounds (sets + 1,) int64 = the equal split of n_blocks blocks (contact._set_blocks: set t runs the blocks
    bounds[t] <= c < bounds[t + 1]); sets <= n_blocks."""
    sets = bounds.shape[0] - 1
    for t in range(sets):
        bounds[t] = (t * n_blocks + sets - 1) // sets
    bounds[sets] = n_blocks


@njit(cache=True)
def block_work(npair, pi, n, block, work):
    """work (n_blocks + 1,) int64: work[c] = the units of work (listed pairs + discs) of the blocks below c, the
    pairs counted by their first disc (pi sorted), blocks of ``block`` discs."""
    n_blocks = work.shape[0] - 1
    lead = pi[:npair]
    work[0] = 0
    for c in range(n_blocks):
        pairs = np.searchsorted(lead, (c + 1) * block) - np.searchsorted(lead, c * block)
        work[c + 1] = work[c] + pairs + min(n, (c + 1) * block) - c * block


@njit(cache=True)
def rebalance(spent, rate, bounds, cut, work, weight, min_gain):
    """Update each set's rate (cycles per unit of work: rate (sets,) float64, 0 = none yet) from the cycles it
    spent in the last force pass (spent (sets,) int64) and move the split bounds (sets + 1,) so that every set's
    predicted time rate_t * work_t is as equal as whole blocks allow (work: block_work's prefix sums; cut: scratch
    like bounds); returns True if bounds moved. Nothing moves, and no rate changes, while a set has spent no
    cycles (no counter, or no pass yet). A split that leaves a set without blocks (possible only as given) is
    replaced by the equal one, its rates forgotten. One step's measure counts at most twice, and at least half, the
    set's average (an outlier, e.g. a thread moved between cores mid-pass, then moves the split a few blocks)."""
    sets = bounds.shape[0] - 1
    n_blocks = work.shape[0] - 1
    if sets > n_blocks:  # a set without blocks in every split: nothing to move (the engine gives each thread several)
        return False
    for t in range(sets):
        if spent[t] <= 0:
            return False
    for t in range(sets):
        if bounds[t + 1] <= bounds[t]:
            equal_split(bounds, n_blocks)
            rate[:] = 0.0
            return True
    for t in range(sets):
        x = spent[t] / (work[bounds[t + 1]] - work[bounds[t]])  # > 0: every block holds a disc
        if rate[t] > 0.0:
            x = min(max(x, 0.5 * rate[t]), 2.0 * rate[t])
        rate[t] = x if rate[t] == 0.0 else rate[t] + weight * (x - rate[t])
    inv_sum = 0.0
    for t in range(sets):
        inv_sum += 1.0 / rate[t]
    # set t's share of the work is (1 / rate_t) / sum_u (1 / rate_u): equal times; each boundary at the nearest block
    total = work[n_blocks]
    acc = 0.0
    prev = 0
    new_max = 0.0
    now = 0.0
    cut[0] = 0
    cut[sets] = n_blocks
    for t in range(1, sets):
        acc += 1.0 / rate[t - 1]
        goal = total * (acc / inv_sum)
        b = np.searchsorted(work, goal)
        if b > 0 and goal - work[b - 1] < work[b] - goal:
            b -= 1
        b = min(max(b, prev + 1), n_blocks - (sets - t))  # every set keeps a block
        cut[t] = b
        prev = b
    for t in range(sets):
        now = max(now, rate[t] * (work[bounds[t + 1]] - work[bounds[t]]))
        new_max = max(new_max, rate[t] * (work[cut[t + 1]] - work[cut[t]]))
    if new_max >= (1.0 - min_gain) * now:
        return False
    for t in range(sets + 1):
        bounds[t] = cut[t]
    return True


def balances() -> bool:
    """True where the split can follow the threads' speed: the machine has the cycle counter (HAS_CYCLES) and numba
    runs its parallel regions on the OpenMP layer (set t on thread t every step). False until numba has run a
    parallel region in this process (it picks the layer then): the first block of steps keeps its split."""
    import numba
    if not HAS_CYCLES:
        return False
    try:
        return numba.threading_layer() == "omp"
    except ValueError:
        return False
