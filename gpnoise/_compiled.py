"""Compiling one source in versions: numba's on-disk cache keeps them apart only by name."""

from __future__ import annotations

from numba import njit, types
from numba.core import cgutils
from numba.core.dispatcher import Dispatcher
from numba.extending import intrinsic


def compiled_version(function, version: str):
    """``function`` (a closure whose values fix sizes) compiled and cached on disk as a version of its own.

    numba names a function's cache files by its qualified name and line, so the versions of one closure
    share one index. Two processes compiling different versions at once (the test workers, from a cold
    cache) each read that index, each take its first free slot, and the last writer's index can point a
    version at the other's code: the wrong version then runs, reading past its arrays. A qualified name
    per version gives each its own index, where concurrent writers store the same code.

    A closure that holds a compiled function in a cell is refused (TypeError): numba keys a closure's disk cache
    by pickling its cells, and a compiled function pickles with an id of its process, so such a version would
    compile again in every new interpreter. Call a module-level compiled function instead (a global, not a cell).
    """
    held = [name for name, cell in zip(function.__code__.co_freevars, function.__closure__ or (), strict=True)
            if isinstance(_contents(cell), Dispatcher)]  # fmt: skip
    if held:
        raise TypeError(f"compiled_version: {function.__qualname__} holds the compiled function(s) {held} in its "
                        "closure, which numba's disk cache cannot key across processes")  # fmt: skip
    function.__qualname__ = f"{function.__qualname__.replace('.<locals>.', '_')}_{version}"
    return njit(cache=True, nogil=True, error_model="numpy")(function)


def _contents(cell) -> object:
    """A closure cell's value (None while the enclosing function has not bound it yet)."""
    try:
        return cell.cell_contents
    except ValueError:
        return None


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
