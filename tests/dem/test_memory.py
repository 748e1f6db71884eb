"""pipeline/dem/memory.py: the prefetch hint changes nothing but is really emitted."""
import platform

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

from pipeline.dem.memory import prefetch


@njit
def _sum_with_prefetches(a, ahead, behind):
    """Sum of a (in order) with a prefetch of an element `ahead` and `behind` every iteration, out of range too."""
    s = 0.0
    for k in range(a.shape[0]):
        prefetch(a, np.uint64(k + ahead))
        prefetch(a, k - behind)
        s += a[k]
    return s


@njit
def _sum_in_order(a):
    s = 0.0
    for k in range(a.shape[0]):
        s += a[k]
    return s


class TestPrefetch:
    def test_changes_no_value_even_far_out_of_range(self):
        a = np.random.default_rng(0).normal(size=5000)
        before = a.copy()
        for ahead, behind in ((64, 0), (10**6, 10**6), (1, 7)):
            assert _sum_with_prefetches(a, ahead, behind) == _sum_in_order(a)
        np.testing.assert_array_equal(a, before)

    def test_any_dtype_and_index_type(self):
        @njit
        def touch(a, i):
            prefetch(a, i)
            prefetch(a, np.uint64(i))
            prefetch(a, np.int32(i))
            return a[0]

        for dtype in (np.float64, np.int64, np.uint8):
            a = np.arange(4, dtype=dtype)
            assert touch(a, 3) == 0

    def test_refuses_what_it_cannot_address(self):
        @njit
        def hint(a):
            prefetch(a, 0)

        @njit
        def float_index(a):
            prefetch(a, 1.5)

        with pytest.raises(TypingError, match="prefetch"):
            hint(np.zeros((2, 2)))
        with pytest.raises(TypingError, match="prefetch"):
            float_index(np.zeros(3))
        with pytest.raises(TypingError, match="prefetch"):  # a strided view: its stride is not used
            hint(np.zeros(6)[::2])

    @pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86 mnemonics")
    def test_emits_a_prefetch_instruction(self):
        a = np.ones(8)
        _sum_with_prefetches(a, 1, 1)  # compiled here: inspect_asm() of an uncompiled dispatcher is empty
        _sum_in_order(a)
        with_, without = ("".join(f.inspect_asm().values()) for f in (_sum_with_prefetches, _sum_in_order))
        assert with_ and without
        assert "prefetcht0" in with_ and "prefetch" not in without
