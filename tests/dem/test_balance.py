"""balance.py: the split of a parallel build's blocks among its threads, from each set's measured cycles."""
import numpy as np
import pytest
from numba import njit

from pipeline.dem import balance
from pipeline.dem.balance import block_work, cycles, equal_split, rebalance
from pipeline.dem.contact import _set_blocks


@njit(cache=False)
def _two_reads(n):
    a = cycles()
    x = 0.0
    for k in range(n):
        x += np.sqrt(k)
    b = cycles()
    return a, b, x


class TestCycles:
    def test_counts_up_where_there_is_a_counter(self):
        a, b, _ = _two_reads(100_000)
        if balance.HAS_CYCLES:
            assert b > a > 0  # the time-stamp counter runs from the machine's start
        else:
            assert a == b == 0  # no counter: the split stays equal


class TestEqualSplit:
    @pytest.mark.parametrize("sets, n_blocks", [(1, 1), (2, 4), (2, 63), (3, 4), (4, 250), (3, 2)])
    def test_equals_the_one_off_split(self, sets, n_blocks):
        bounds = np.empty(sets + 1, np.int64)
        equal_split(bounds, n_blocks)
        want = [_set_blocks(t, sets, n_blocks) for t in range(sets)]
        assert list(zip(bounds[:-1], bounds[1:])) == want


class TestBlockWork:
    def test_pairs_and_discs_per_block(self):
        rng = np.random.default_rng(2)
        n, block = 1000, 64
        pi = np.sort(rng.integers(0, n, 3000)).astype(np.int32)
        pi = np.concatenate([pi, np.zeros(50, np.int32)])  # stale entries past the live pairs are not counted
        n_blocks = -(-n // block)
        work = np.empty(n_blocks + 1, np.int64)
        block_work(3000, pi, n, block, work)
        pairs = np.bincount(pi[:3000] // block, minlength=n_blocks)
        discs = np.diff(np.minimum(np.arange(n_blocks + 1) * block, n))
        np.testing.assert_array_equal(np.diff(work), pairs + discs)
        assert work[0] == 0 and work[-1] == 3000 + n


def _work(units):
    return np.concatenate([[0], np.cumsum(units)]).astype(np.int64)


def _split(sets, n_blocks):
    b = np.empty(sets + 1, np.int64)
    equal_split(b, n_blocks)
    return b


def _times(rate, bounds, work):
    return np.array([rate[t] * (work[bounds[t + 1]] - work[bounds[t]]) for t in range(len(rate))])


class TestRebalance:
    def test_no_counter_moves_nothing(self):
        work = _work(np.full(8, 100))
        bounds, rate = _split(2, 8), np.zeros(2)
        assert not rebalance(np.zeros(2, np.int64), rate, bounds, np.empty(3, np.int64), work, 0.3, 0.02)
        np.testing.assert_array_equal(bounds, [0, 4, 8])
        assert not rate.any()
        rate[:] = 100.0  # one set without a measure: no rate changes, not even the other set's
        assert not rebalance(np.array([10**6, 0], np.int64), rate, bounds, np.empty(3, np.int64), work, 0.3, 0.02)
        np.testing.assert_array_equal(rate, [100.0, 100.0])

    def test_a_set_without_blocks_gets_the_equal_split(self):
        work = _work(np.full(6, 100))
        bounds, rate = np.array([0, 3, 3, 6], np.int64), np.array([50.0, 60.0, 70.0])
        assert rebalance(np.array([100, 100, 100], np.int64), rate, bounds, np.empty(4, np.int64), work, 0.3, 0.02)
        np.testing.assert_array_equal(bounds, [0, 2, 4, 6])
        assert not rate.any()  # measured on the old split: forgotten

    def test_equal_rates_keep_an_even_split(self):
        work = _work(np.full(8, 100))
        bounds, rate = _split(2, 8), np.zeros(2)
        spent = np.array([40_000, 40_000], np.int64)  # 100 cycles a unit on both
        assert not rebalance(spent, rate, bounds, np.empty(3, np.int64), work, 0.3, 0.02)
        np.testing.assert_array_equal(bounds, [0, 4, 8])
        np.testing.assert_allclose(rate, [100.0, 100.0])  # the first measure is taken whole

    def test_a_slow_set_gets_fewer_blocks(self):
        """Set 0 at twice set 1's cycles per unit: it gets a third of the work, and the predicted times come out
        equal to within a block."""
        units = np.full(30, 100)
        work = _work(units)
        bounds, rate = _split(2, 30), np.zeros(2)
        spent = np.array([200 * 1500, 100 * 1500], np.int64)
        assert rebalance(spent, rate, bounds, np.empty(3, np.int64), work, 0.3, 0.02)
        np.testing.assert_array_equal(bounds, [0, 10, 30])
        t = _times(rate, bounds, work)
        assert t.max() - t.min() <= rate.max() * units.max()

    def test_three_sets_uneven_blocks(self):
        rng = np.random.default_rng(4)
        units = rng.integers(50, 150, 40)
        work = _work(units)
        bounds, rate = _split(3, 40), np.zeros(3)
        per_unit = np.array([90.0, 150.0, 60.0])
        spent = (per_unit * np.diff(work[bounds])).astype(np.int64)
        before = _times(per_unit, bounds, work).max()
        assert rebalance(spent, rate, bounds, np.empty(4, np.int64), work, 0.3, 0.02)
        assert bounds[0] == 0 and bounds[-1] == 40 and np.all(np.diff(bounds) >= 1)
        after = _times(rate, bounds, work)
        assert after.max() < 0.8 * before
        # each boundary is the block boundary nearest its goal: set t's share of the work is (1 / r_t) / sum (1 / r)
        goals = work[-1] * np.cumsum(1.0 / rate)[:-1] / np.sum(1.0 / rate)
        for b, goal in zip(bounds[1:-1], goals):
            assert abs(work[b] - goal) <= np.abs(work - goal).min()

    def test_extreme_rates_leave_every_set_a_block(self):
        work = _work(np.full(6, 100))
        bounds, rate = _split(3, 6), np.zeros(3)
        spent = np.array([10**9, 1, 1], np.int64)  # set 0 a billion times slower
        assert rebalance(spent, rate, bounds, np.empty(4, np.int64), work, 0.3, 0.02)
        np.testing.assert_array_equal(bounds, [0, 1, 3, 6])  # the slow set keeps one block; the others share

    def test_rates_average_over_steps_and_clip_outliers(self):
        work = _work(np.full(8, 100))
        bounds, rate, cut = _split(2, 8), np.zeros(2), np.empty(3, np.int64)
        rebalance(np.array([40_000, 40_000], np.int64), rate, bounds, cut, work, 0.3, 0.02)
        rebalance(np.array([48_000, 40_000], np.int64), rate, bounds, cut, work, 0.3, 0.02)
        np.testing.assert_allclose(rate, [100 + 0.3 * 20, 100.0])
        rate[:] = 100.0
        bounds = _split(2, 8)
        rebalance(np.array([10**9, 4], np.int64), rate, bounds, cut, work, 0.3, 0.02)
        # a measure counts as at most 2 x and at least half the average
        np.testing.assert_allclose(rate, [100 + 0.3 * 100, 100 - 0.3 * 50])

    def test_small_gains_do_not_move(self):
        """A predicted gain under min_gain leaves the split (a move costs a new partition)."""
        work = _work(np.full(100, 100))
        bounds, rate = _split(2, 100), np.zeros(2)
        spent = np.array([103 * 5000, 100 * 5000], np.int64)  # 3 % apart: the best split (49 + 51) gains 1 %
        assert not rebalance(spent, rate, bounds, np.empty(3, np.int64), work, 0.3, 0.02)
        np.testing.assert_array_equal(bounds, [0, 50, 100])
        assert rebalance(spent, np.zeros(2), bounds, np.empty(3, np.int64), work, 0.3, 0.001)

    def test_more_sets_than_blocks_moves_nothing(self):
        work = _work(np.full(2, 100))
        bounds = _split(3, 2)
        assert not rebalance(np.array([5, 9, 7], np.int64), np.zeros(3), bounds, np.empty(4, np.int64), work, 0.3,
                             0.02)
