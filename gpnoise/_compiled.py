"""Compiling one source in versions: numba's on-disk cache keeps them apart only by name."""

from __future__ import annotations

from numba import njit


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
