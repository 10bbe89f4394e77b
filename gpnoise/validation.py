"""Input checks shared by every layer: measurements, times, kernels, grids.

Each raises :class:`gpnoise.InputError` with a one-line message that names the argument.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gpnoise._arrays import as_float_array
from gpnoise._constants import REGULAR_GRID_RTOL
from gpnoise.errors import InputError, shown
from gpnoise.kernels import Kernel

__all__ = ["check_choice", "check_integer", "check_kernels", "check_keywords", "check_measurements",
           "check_number", "check_rng", "check_times", "regular_spacing"]  # fmt: skip


def check_measurements(z: object, measurement_dim: int | None = None, empty: bool = False) -> np.ndarray:
    """z as a float array of shape (T, m); NaN marks a missing entry, inf is an error. ``empty``: T = 0 is
    allowed (a sensor that never reported)."""
    array = as_float_array("z", z)
    if array.ndim == 1:
        array = array[:, None] if array.size or measurement_dim is None else array.reshape(0, measurement_dim)
    if array.ndim != 2 or (array.shape[0] == 0 and not empty) or array.shape[1] == 0:
        raise InputError(f"z: expected shape (T, m) or (T,) with T >= 1, got shape {np.shape(z)}")
    if measurement_dim is not None and array.shape[1] != measurement_dim:
        raise InputError(f"z: expected {measurement_dim} columns (the rows of H), got shape {array.shape}")
    if np.any(np.isinf(array)):
        raise InputError("z: contains infinite entries (use NaN for a missing measurement)")
    return array


def check_times(t: object, num_steps: int) -> np.ndarray:
    """t as a strictly increasing finite float array of shape (T,); defaults to 0..T-1."""
    if t is None:
        return np.arange(num_steps, dtype=float)
    times = as_float_array("t", t).ravel()
    if times.size != num_steps:
        raise InputError(f"t: expected {num_steps} times (one per row of z), got {times.size}")
    if not np.all(np.isfinite(times)):
        raise InputError("t: contains NaN or infinite times")
    if np.any(times[1:] <= times[:-1]):  # where, only on failure
        i = int(np.flatnonzero(times[1:] <= times[:-1])[0]) + 1
        raise InputError(
            f"t: times must be strictly increasing; t[{i}] = {shown(times[i])} "
            f"follows t[{i - 1}] = {shown(times[i - 1])}"
        )
    return times


def check_kernels(noise: object, measurement_dim: int) -> list[Kernel]:
    """One kernel per measurement axis: a single kernel is shared (independent draws per axis); a
    :class:`gpnoise.kernels.Coregional` or :class:`gpnoise.kernels.LMC` covers every axis at once (a list of
    that one)."""
    from gpnoise.kernels.coregional import LMC, Coregional

    if isinstance(noise, Kernel):
        return [noise] * measurement_dim
    if isinstance(noise, (Coregional, LMC)):
        if noise.axes != measurement_dim:
            raise InputError(
                f"noise: the {type(noise).__name__} noise has {noise.axes} axes; the measurements have "
                f"{measurement_dim}"
            )
        return [noise]
    if isinstance(noise, Sequence) and not isinstance(noise, str):
        kernels = list(noise)
        if len(kernels) != measurement_dim or not all(isinstance(k, Kernel) for k in kernels):
            raise InputError(
                f"noise: expected a Kernel or a list of {measurement_dim} Kernels (one per axis), got {noise!r}"
            )
        return kernels
    raise InputError(f"noise: expected a Kernel or a list of Kernels, got {noise!r}")


def regular_spacing(times: np.ndarray) -> float:
    """The spacing of a regular grid; InputError if the grid is irregular."""
    if times.size < 2:
        return 1.0
    gaps = np.diff(times)
    spacing = float(np.mean(gaps))
    if np.max(np.abs(gaps - spacing)) > REGULAR_GRID_RTOL * spacing:
        raise InputError("t: the 'ar' method needs a regular time grid; use 'augmented' or 'exact' for irregular times")
    return spacing


def check_choice(name: str, value: object, choices: Sequence[str]) -> str:
    """``value`` if it is one of the strings ``choices``; InputError listing them otherwise."""
    if not isinstance(value, str) or value not in choices:
        raise InputError(f"{name}: expected one of {', '.join(choices)}, got {shown(value)}")
    return value


def check_integer(name: str, value: object, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum`` (not a bool or a float); InputError otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise InputError(f"{name}: expected an integer >= {minimum}, got {shown(value)}")
    return int(value)


def check_rng(rng: object, name: str = "rng") -> np.random.Generator:
    """A NumPy Generator from a seed, a Generator or None; InputError naming ``name`` for anything else."""
    message = f"{name}: expected a seed (a non-negative integer) or a numpy Generator, got "
    if isinstance(rng, bool):
        raise InputError(message + repr(rng))
    try:
        return np.random.default_rng(rng)
    except (TypeError, ValueError):
        raise InputError(message + shown(rng)) from None


def check_number(name: str, value: object, low: float | None = None, high: float | None = None,
                 inclusive: bool = False) -> float:  # fmt: skip
    """A finite real scalar (not a bool, not text) within (low, high), or [low, high] if ``inclusive``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{name}: expected a number, got {shown(value)}")
    number = float(value)
    below = low is not None and (number < low if inclusive else number <= low)
    above = high is not None and (number > high if inclusive else number >= high)
    if not np.isfinite(number) or below or above:
        bounds = (
            f"{'[' if inclusive else '('}{low if low is not None else '-inf'}, {high if high is not None else 'inf'}"
        )
        raise InputError(f"{name}: expected a finite number in {bounds}{']' if inclusive else ')'}, got {shown(value)}")
    return number


def check_keywords(caller: str, keywords: dict, target: object, passed_on: Sequence[str] = ()) -> None:
    """InputError naming ``caller`` when ``keywords`` (its ``**kwargs``) holds a name that ``target``, the function
    they are passed on to, does not take; ``passed_on`` are the names the caller sets itself (not the user's)."""
    import inspect

    accepted = [name for name, parameter in inspect.signature(target).parameters.items()
                if parameter.kind in (parameter.KEYWORD_ONLY, parameter.POSITIONAL_OR_KEYWORD)
                and name not in passed_on]  # fmt: skip
    unknown = sorted(set(keywords) - set(accepted))
    if unknown:
        raise InputError(f"{caller}: unknown keyword argument(s) {', '.join(unknown)} (it passes on "
                         f"{', '.join(accepted)} to {target.__name__})")  # fmt: skip
