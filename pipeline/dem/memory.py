"""Software prefetch for the step kernels: fetch a cache line a few iterations before it is used.

On scenes whose arrays far exceed the caches (256000 discs: ~80 MB touched per step) the pair kernel waits on
memory: the second disc of each pair lies anywhere in the arrays, and the core's window holds too few pairs for
the hardware to run far enough ahead on its own. A prefetch asks for the line early. It reads nothing into a
register, writes nothing and never faults (whatever the address, also past an array's end), so it cannot change
a result; it only costs an instruction, which is why kernels.Features turns it on for large scenes only
(pipeline/bench/ENGINE.md).
"""
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

_READ, _KEEP_IN_ALL_LEVELS, _DATA = 0, 3, 1  # llvm.prefetch's rw, locality and cache-type arguments


@intrinsic
def prefetch(typingctx, a, idx):
    """Hint: bring the cache line of a[idx] (a: 1-D C-contiguous array, idx: an integer, unchecked) into the
    caches for a read soon. No effect on any value; an index out of range is harmless (the address is never
    loaded)."""
    if not (isinstance(a, types.Array) and a.ndim == 1 and a.layout == "C" and isinstance(idx, types.Integer)):
        return None  # numba reports a typing error naming the arguments (a strided view would need its stride)

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        itemsize = context.get_abi_sizeof(context.get_data_type(sig.args[0].dtype))
        i64 = ir.IntType(64)
        offset = builder.mul(context.cast(builder, args[1], sig.args[1], types.int64), ir.Constant(i64, itemsize))
        # integer arithmetic, not a getelementptr: an address past the end is then no undefined behaviour
        addr = builder.inttoptr(builder.add(builder.ptrtoint(ary.data, i64), offset), ir.IntType(8).as_pointer())
        fnty = ir.FunctionType(ir.VoidType(), [ir.IntType(8).as_pointer()] + [ir.IntType(32)] * 3)
        # named by llvmlite for its pointer type (llvm.prefetch.p0 or .p0i8, by LLVM version)
        fn = builder.module.declare_intrinsic("llvm.prefetch", [ir.IntType(8).as_pointer()], fnty)
        builder.call(fn, [addr] + [ir.Constant(ir.IntType(32), c) for c in (_READ, _KEEP_IN_ALL_LEVELS, _DATA)])
        return context.get_dummy_value()

    return types.void(a, idx), codegen


#: blocks at least this long are put on 2 MB pages (pack); smaller ones would only round the memory up
HUGE_MIN_BYTES = 1 << 20
_HUGE_PAGE = 2 << 20
_ALIGN = 64  # a cache line: no two arrays share one


def pack(arrays):
    """Copies of ``arrays`` (ndarrays) laid out one after another, each at a cache-line boundary, in one fresh
    block of anonymous memory; a block of HUGE_MIN_BYTES or more starts at a 2 MB boundary and the kernel is
    asked to back it with 2 MB pages (Linux transparent huge pages, madvise; where they are refused or unknown the
    block has ordinary pages and works the same). Returns the copies: C-contiguous, writeable, equal bit for bit,
    each keeping the block alive.

    Why: in a process that has allocated much before, or holds several scenes, an array's 4 kB pages can lie
    anywhere in physical memory, and pages that collide in the physically indexed L2 cost misses (a scaling run
    measured its 16000-disc scene 20 - 30 % slower than in a process of its own; pipeline/bench/ENGINE.md). One
    block on 2 MB pages is physically contiguous and needs one TLB entry per 2 MB. Nothing changed in a fresh
    process of one scene."""
    import mmap
    arrays = [np.ascontiguousarray(a) for a in arrays]
    offsets, size = [], 0
    for a in arrays:
        offsets.append(size)
        size += -(-max(a.nbytes, 1) // _ALIGN) * _ALIGN
    private = hasattr(mmap, "MAP_PRIVATE") and hasattr(mmap, "MAP_ANONYMOUS")  # POSIX; Windows has neither
    huge = private and size >= HUGE_MIN_BYTES and hasattr(mmap, "MADV_HUGEPAGE")
    # whole 2 MB pages from a 2 MB boundary on (a huge page is only given for a fully advised, aligned 2 MB)
    length = -(-size // _HUGE_PAGE) * _HUGE_PAGE if huge else size
    if private:
        # private: shared anonymous memory is shmem, whose huge pages are configured apart (mostly off)
        block = mmap.mmap(-1, max(1, length + (_HUGE_PAGE if huge else 0)),
                          flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        raw = np.frombuffer(block, np.uint8)
    else:  # one ordinary allocation, 64-byte aligned by hand
        raw = np.empty(size + _ALIGN, np.uint8)
        raw = raw[(-raw.ctypes.data) % _ALIGN:]
    start = (-raw.ctypes.data) % _HUGE_PAGE if huge else 0
    if huge:
        try:
            block.madvise(mmap.MADV_HUGEPAGE, start, length)
        except OSError:  # huge pages switched off for this process or kernel: ordinary pages
            pass
    out = []
    for a, off in zip(arrays, offsets):
        view = raw[start + off:start + off + a.nbytes].view(a.dtype).reshape(a.shape)
        view[...] = a
        out.append(view)
    return out
