"""The ``filter`` command's configuration: a TOML or JSON file with sections system, noise and filter, every key
checked, parsed once into a system, a noise family and its kernel."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from gpnoise.errors import InputError

__all__ = ["FILTER_KEYS", "FILTER_METHODS", "SECTIONS", "SYSTEM_KEYS", "check_keys", "filter_system",
           "load_config", "noise_kernel", "number_setting", "parse_float"]  # fmt: skip


#: What each section of a filter configuration accepts (model-specific keys in SYSTEM_KEYS).
SECTIONS = ("system", "noise", "filter")


SYSTEM_KEYS = {
    "constant_velocity": ("accel_var", "position_var", "velocity_var"),
    "random_walk": ("process_var", "position_var"),
    "matrices": ("F", "H", "Q", "x0", "P0"),
}


FILTER_KEYS = ("method", "window")


FILTER_METHODS = ("augmented", "exact", "kalman", "paper", "paper_conditioned", "ar")


def load_config(path: str | None) -> dict:
    """A TOML or JSON filter configuration (sections system, noise, filter), every key checked."""
    if path is None:
        return {}
    import json
    import tomllib

    from gpnoise._arrays import read_text

    file = Path(path)
    kind = "JSON" if file.suffix.lower() == ".json" else "TOML"
    text = read_text(file)
    try:
        config = json.loads(text) if kind == "JSON" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        raise InputError(f"{path}: not valid {kind}: {error}") from None
    if not isinstance(config, dict):
        raise InputError(f"{path}: expected a {kind} table with sections system, noise, filter")
    unknown = set(config) - set(SECTIONS)
    if unknown:
        raise InputError(f"{path}: unknown section(s) {', '.join(sorted(unknown))} (expected system, noise, filter)")
    for section in SECTIONS:
        if not isinstance(config.get(section, {}), dict):
            raise InputError(f"{path}: [{section}] must be a table of settings")
    return config


def number_setting(where: str, name: str, value: object, positive: bool = True) -> float:
    """A finite number (not a boolean or a string), positive unless ``positive`` is False (then >= 0)."""
    import math

    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: {name} must be a finite number, got {value!r}")
    if (value <= 0) if positive else (value < 0):
        raise InputError(f"{where}: {name} must be {'positive' if positive else 'non-negative'}, got {value!r}")
    return float(value)


def check_keys(where: str, settings: dict, accepted: Sequence[str]) -> None:
    unknown = sorted(set(settings) - set(accepted))
    if unknown:
        raise InputError(f"{where}: unknown setting(s) {', '.join(unknown)} (accepted: {', '.join(accepted)})")


def filter_system(settings: dict, times, axes: int, first):
    from dataclasses import replace

    import numpy as np

    from gpnoise.system import LinearGaussian, constant_velocity, random_walk

    model = settings.get("model", "constant_velocity")
    if not isinstance(model, str) or model not in SYSTEM_KEYS:
        raise InputError(f"system: unknown model {model!r} (expected constant_velocity, random_walk or matrices)")
    check_keys(f"system (model {model})", settings, ("model", *SYSTEM_KEYS[model]))
    where = "system"
    if model == "constant_velocity":
        accel = number_setting(where, "accel_var", settings.get("accel_var", 1.0), positive=False)
        base = constant_velocity(None, accel, axes)  # continuous: discretised exactly on every gap
        x0 = np.zeros(2 * axes)
        x0[0::2] = first
        variances = [number_setting(where, key, settings.get(key, 1.0)) for key in ("position_var", "velocity_var")]
        system = replace(base, x0=x0, P0=np.diag(np.tile(variances, axes)))
        return system, [n for axis in range(axes) for n in (f"p{axis}", f"v{axis}")]
    if model == "random_walk":
        q = number_setting(where, "process_var", settings.get("process_var", 0.0), positive=False)
        position = number_setting(where, "position_var", settings.get("position_var", 1.0))
        system = replace(random_walk(q, axes), x0=first, P0=position * np.eye(axes))
        return system, [f"p{axis}" for axis in range(axes)]
    missing = [key for key in SYSTEM_KEYS["matrices"] if key not in settings]
    if missing:
        raise InputError(f"system: the 'matrices' model needs F, H, Q, x0 and P0 (missing {', '.join(missing)})")
    system = LinearGaussian(**{key: settings[key] for key in SYSTEM_KEYS["matrices"]})
    return system, [f"x{i}" for i in range(system.state_dim)]


def noise_kernel(settings: dict, dims: int):
    """The noise kernel from [noise]: ``kernel`` and exactly the family's parameters, over ``dims`` axes (a list
    of one kernel per axis for a scaled family, a Coregional or LMC for a coregionalised one)."""
    from gpnoise.families.registry import family

    fam = family(settings.get("kernel", "matern32+white"), dims=dims)
    check_keys(f"noise (kernel {fam.name})", settings, ("kernel", *fam.param_names))
    missing = [name for name in fam.param_names if name not in settings]
    if missing:
        raise InputError(f"noise: kernel {fam.name} needs {', '.join(fam.param_names)} (missing {', '.join(missing)})")
    params = {name: number_setting("noise", name, settings[name]) for name in fam.param_names}
    return fam, fam.kernels(params)


def parse_float(where: str, text: str) -> float:
    """A command-line number: plain decimal, finite (no '1_000', 'true' or 'nan')."""
    import math

    cell = text.strip()
    try:
        value = float(cell) if cell.isascii() and "_" not in cell else math.nan
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise InputError(f"{where}: expected a finite number, got {text!r}")
    return value
