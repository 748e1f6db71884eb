"""Software prefetch for the step kernels: fetch a cache line a few iterations before it is used.

On scenes whose arrays far exceed the caches (256000 discs: ~80 MB touched per step) the pair kernel waits on
memory: the second disc of each pair lies anywhere in the arrays, and the core's window holds too few pairs for
the hardware to run far enough ahead on its own. A prefetch asks for the line early. It reads nothing into a
register, writes nothing and never faults (whatever the address, also past an array's end), so it cannot change
a result; it only costs an instruction, which is why kernels.Features turns it on for large scenes only
(README, "Performance").
"""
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
