"""pipeline/dem/memory.py: the prefetch hint changes nothing but is really emitted; pack lays arrays out in one block."""
import platform

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

from pipeline.dem.memory import HUGE_MIN_BYTES, pack, prefetch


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


def root(a):
    """The object at the end of an array's .base chain (for pack's copies: the block's mmap)."""
    while isinstance(a, np.ndarray) and a.base is not None:
        a = a.base
    return a


class TestPack:
    def test_copies_are_equal_aligned_apart_and_writeable(self):
        rng = np.random.default_rng(0)
        arrays = [rng.normal(size=1001), rng.integers(-9, 9, (37, 2)).astype(np.int32), np.ones(5, np.uint8),
                  np.zeros(0), rng.normal(size=(3, 4, 5))[:, ::2]]  # the last one not contiguous
        out = pack(arrays)
        assert len(out) == len(arrays)
        for a, b in zip(arrays, out):
            assert b.dtype == a.dtype and b.shape == a.shape and np.array_equal(a, b)
            assert b.flags.c_contiguous and b.flags.writeable
            assert b.ctypes.data % 64 == 0
            assert root(b) is root(out[0])  # one block
        spans = sorted((b.ctypes.data, b.ctypes.data + b.nbytes) for b in out if b.nbytes)
        assert all(e <= s for (_, e), (s, _) in zip(spans, spans[1:]))  # no two overlap
        out[0][:] = -1.0
        assert not np.any(arrays[0] == -1.0) and np.all(out[1] == arrays[1])  # copies, apart

    def test_without_private_mappings_one_ordinary_allocation(self, monkeypatch):
        import mmap
        monkeypatch.delattr(mmap, "MAP_PRIVATE", raising=False)  # as on Windows
        arrays = [np.arange(HUGE_MIN_BYTES // 8 + 5, dtype=np.float64), np.arange(7, dtype=np.int32)]
        out = pack(arrays)
        for a, b in zip(arrays, out):
            assert np.array_equal(a, b) and b.dtype == a.dtype and b.ctypes.data % 64 == 0
        assert not isinstance(root(out[0]), mmap.mmap) and root(out[0]) is root(out[1])  # one numpy block

    @pytest.mark.skipif(platform.system() != "Linux", reason="transparent huge pages are Linux's")
    def test_a_large_block_starts_at_a_huge_page_boundary(self):
        big = pack([np.arange(HUGE_MIN_BYTES // 8 + 1, dtype=np.float64), np.ones(3)])
        assert big[0].ctypes.data % (2 << 20) == 0
        small = pack([np.ones(100)])
        assert small[0].nbytes == 800 and np.all(small[0] == 1.0)

    def test_a_simulation_keeps_its_step_arrays_in_one_block(self, monkeypatch):
        from pipeline.dem import CellControl, ContactLaw, Simulation, simulation
        from .helpers import KN, KT, RHO, THICK, random_gas
        monkeypatch.setattr(simulation, "MIN_PARTICLES_PER_THREAD", 1)  # let 200 discs use 2 threads
        pos, r, H = random_gas(200, seed=3)
        sim = Simulation(pos, r, H, density=RHO, thickness=THICK, law=ContactLaw(KN, KT, 0.5), dt=1e-7)
        block = root(sim._s)
        for a in (sim._v, sim._F, sim._fpair, sim._pair_scratch, sim._nl.i, sim._nl.spring, sim._nl.csr_ent):
            assert root(a) is block
        before = sim.state()
        import numba
        if numba.config.NUMBA_NUM_THREADS < 2:
            pytest.skip("needs 2 numba threads")
        sim.threads = 2  # two scratch sets: everything is packed again, into a new block
        sim.run(10, CellControl(("strain", "strain"), strain_rate=(1.0, 1.0)), record_every=10)
        assert sim._pair_scratch.shape[0] == 2
        assert root(sim._nl.i) is root(sim._s) is root(sim._pair_scratch) is not block
        assert sim.step == before["step"] + 10
