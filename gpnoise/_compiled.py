"""Compiling one source in versions: numba's on-disk cache keeps them apart only by name."""

from __future__ import annotations

from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic


def compiled_version(function, version: str):
    """``function`` (a closure whose values fix sizes) compiled and cached on disk as a version of its own.

    numba names a function's cache files by its qualified name and line, so the versions of one closure
    share one index. Two processes compiling different versions at once (the test workers, from a cold
    cache) each read that index, each take its first free slot, and the last writer's index can point a
    version at the other's code: the wrong version then runs, reading past its arrays. A qualified name
    per version gives each its own index, where concurrent writers store the same code.
    """
    function.__qualname__ = f"{function.__qualname__.replace('.<locals>.', '_')}_{version}"
    return njit(cache=True, nogil=True, error_model="numpy")(function)


@intrinsic
def local_zeros(typingctx, count):
    """A pointer to ``count`` (a compile-time constant) zeroed float64 on the compiled function's stack:
    with numba.carray, a small fixed-size array that LLVM can keep in registers, unlike a heap array."""
    if not isinstance(count, types.IntegerLiteral):
        return None
    size = max(count.literal_value, 1)

    def codegen(context, builder, signature, args):
        element = context.get_value_type(types.float64)
        pointer = cgutils.alloca_once(builder, element, size=size)
        cgutils.memset(builder, pointer, context.get_constant(types.intp, 8 * size), 0)
        return pointer

    return types.CPointer(types.float64)(count), codegen
