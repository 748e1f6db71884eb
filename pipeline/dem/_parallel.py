"""Parallel and serial builds of one kernel source.

``twins(f)`` compiles f twice: with numba ``parallel=True`` (its ``prange`` loops run over threads) and
without (``prange`` is a plain ``range``: no parallel region is launched, which costs ~1 us with OpenMP
and 100+ us with numba's workqueue on a busy machine). The step loop calls the serial build when one
thread is used. Both builds do the same arithmetic in the same order: the kernels loop over fixed
chunks and combine chunk sums in chunk order, so results are bit-identical for any thread count.
"""
import types

from numba import njit


def twins(f):
    """(parallel build, serial build) of the Python function f; the serial one is named f_serial."""
    g = types.FunctionType(f.__code__, f.__globals__, f.__name__ + "_serial", f.__defaults__, f.__closure__)
    g.__qualname__ = f.__qualname__ + "_serial"  # its own numba cache file
    g.__doc__ = f.__doc__
    return njit(cache=True, parallel=True)(f), njit(cache=True)(g)
