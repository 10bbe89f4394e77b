"""The ``filter`` command's configuration: a TOML or JSON file with sections system, noise and filter, every key
checked, parsed once into a system, a noise family and its kernel."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from gpnoise.errors import InputError

__all__ = ["DEFAULT_DRAWS", "DEFAULT_FAMILY", "FILTER_KEYS", "FILTER_METHODS", "SECTIONS",
           "SYSTEM_KEYS", "FitFile", "check_keys", "filter_system", "load_config", "noise_kernel", "number_setting",
           "parse_float", "read_config", "read_fit", "state_names"]  # fmt: skip


#: What each section of a filter configuration accepts (model-specific keys in SYSTEM_KEYS).
SECTIONS = ("system", "noise", "filter")


#: The motion models' [system] keys: the intensity (named as in gpnoise.system.random_walk / constant_velocity /
#: constant_acceleration and the fitting layer) and prior_var, the starting variance of every state component
#: (default 1 in the data's units: the state starts at the first observed values, not at zero as in the library).
SYSTEM_KEYS = {
    "random_walk": ("position_var", "prior_var"),
    "constant_velocity": ("accel_var", "prior_var"),
    "constant_acceleration": ("jerk_var", "prior_var"),
    "matrices": ("F", "H", "Q", "x0", "P0"),
}


FILTER_KEYS = ("method", "window", "k_min")


#: The one default family of every command that fits or filters.
DEFAULT_FAMILY = "matern32+white"


FILTER_METHODS = ("augmented", "exact", "kalman", "paper", "paper_conditioned", "ar")


def load_config(path: str | None) -> dict:
    """A TOML or JSON filter configuration (sections system, noise, filter), every key checked."""
    return {} if path is None else read_config(path, SECTIONS)


def read_config(path: str, sections: Sequence[str]) -> dict:
    """A TOML or JSON configuration with only the given sections, each a table."""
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
    listed = ", ".join(sections)
    if not isinstance(config, dict):
        raise InputError(f"{path}: expected a {kind} table with sections {listed}")
    unknown = set(config) - set(sections)
    if unknown:
        raise InputError(f"{path}: unknown section(s) {', '.join(sorted(unknown))} (expected {listed})")
    for section in sections:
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


def filter_system(settings: dict, axes: int, first):
    """The system of [system] over ``axes`` axes and its state's names: a motion model of
    :func:`gpnoise.system.motion_model` (its intensity required, no silent default) starting at the first
    observed values ``first`` (axes,), or the matrices F, H, Q, x0, P0."""
    from dataclasses import replace

    import numpy as np

    from gpnoise.families.motion import MOTIONS
    from gpnoise.system import LinearGaussian, motion_model

    model = settings.get("model", "constant_velocity")
    if not isinstance(model, str) or model not in SYSTEM_KEYS:
        raise InputError(f"system: unknown model {model!r} (expected {', '.join(SYSTEM_KEYS)})")
    check_keys(f"system (model {model})", settings, ("model", *SYSTEM_KEYS[model]))
    if model == "matrices":
        missing = [key for key in SYSTEM_KEYS["matrices"] if key not in settings]
        if missing:
            raise InputError(f"system: the 'matrices' model needs F, H, Q, x0 and P0 (missing {', '.join(missing)})")
        system = LinearGaussian(**{key: settings[key] for key in SYSTEM_KEYS["matrices"]})
        return system, [f"x{i}" for i in range(system.state_dim)]
    order, intensity = MOTIONS[model]
    if intensity not in settings:
        flag = "--" + intensity.replace("_", "-")
        raise InputError(f"system: the {model} model needs its intensity {intensity} ({flag} or [system] {intensity})")
    q = number_setting("system", intensity, settings[intensity], positive=False)
    prior_var = number_setting("system", "prior_var", settings.get("prior_var", 1.0))
    x0 = np.zeros((axes, order))
    x0[:, 0] = first
    system = replace(motion_model(model, q, axes, prior_var), x0=x0.ravel())
    return system, state_names(order, axes)


def state_names(order: int, axes: int) -> list[str]:
    """The output columns of a motion model's state: p<a>, v<a>, a<a> (position, velocity, acceleration) per axis."""
    return [f"{letter}{axis}" for axis in range(axes) for letter in "pva"[:order]]


def noise_kernel(settings: dict, dims: int):
    """The noise kernel from [noise]: ``kernel`` and exactly the family's parameters, over ``dims`` axes (a list
    of one kernel per axis for a scaled family, a Coregional or LMC for a coregionalised one)."""
    from gpnoise.families.registry import family

    fam = family(settings.get("kernel", DEFAULT_FAMILY), dims=dims)
    check_keys(f"noise (kernel {fam.name})", settings, ("kernel", *fam.param_names))
    missing = [name for name in fam.param_names if name not in settings]
    if missing:
        raise InputError(f"noise: kernel {fam.name} needs {', '.join(fam.param_names)} (missing {', '.join(missing)})")
    params = {name: number_setting("noise", name, settings[name]) for name in fam.param_names}
    return fam, fam.kernels(params)


@dataclass(frozen=True)
class FitFile:
    """A fit read for ``gpnoise filter --noise``: the family's name, its motion model (a fit from measurements)
    or None, and either the parameters (the JSON of ``gpnoise fit --json``) or the posterior DataTree (the
    NetCDF of ``gpnoise fit --out``)."""

    path: str
    kernel: str
    system: str | None
    params: dict | None
    posterior: object | None

    def settings(self) -> dict:
        """The fit as a [noise] section: its family and parameters (a JSON fit of a noise series)."""
        return {"kernel": self.kernel, **self.params}

    def draws(self, count: int | None, plug_in: bool) -> tuple[dict | object, int | None]:
        """What ``filter_draws`` propagates and how many draws: the JSON's parameters (one draw), the posterior
        mean (``plug_in``), or ``count`` (default 200) of the posterior's draws."""
        import numpy as np

        if self.posterior is None:
            return {name: np.array([value]) for name, value in self.params.items()}, None
        if plug_in:
            posterior = self.posterior["posterior"]
            return {name: np.array([float(posterior[name].mean())]) for name in posterior.data_vars}, None
        size = self.posterior["posterior"].sizes["chain"] * self.posterior["posterior"].sizes["draw"]
        return self.posterior, min(count or DEFAULT_DRAWS, size)


#: Posterior draws ``gpnoise filter --noise post.nc`` propagates unless --draws says otherwise.
DEFAULT_DRAWS = 200


def read_fit(path: str) -> FitFile:
    """The fit at ``path``: JSON (``gpnoise fit --json``) or NetCDF (``gpnoise fit --out``), checked."""
    import json

    from gpnoise._arrays import decode_text, read_bytes

    file = Path(path)
    data = read_bytes(file)
    if data.startswith((b"\x89HDF", b"CDF")):
        import xarray as xr

        try:
            tree = xr.open_datatree(file)
        except (OSError, ValueError) as error:
            raise InputError(f"--noise: {path} is not a posterior NetCDF: {error}") from None
        kernel = tree.attrs.get("gpnoise_family")
        if kernel is None or "posterior" not in tree.children:
            raise InputError(f"--noise: {path} has no gpnoise posterior (write one with gpnoise fit --out)")
        return FitFile(path, str(kernel), tree.attrs.get("gpnoise_system"), None, tree.load())
    try:
        payload = json.loads(decode_text(file, data))
    except json.JSONDecodeError as error:
        raise InputError(f"--noise: {path} is neither JSON (gpnoise fit --json) nor NetCDF: {error}") from None
    if not isinstance(payload, dict) or not isinstance(payload.get("kernel"), str) or not isinstance(
            payload.get("params"), dict):  # fmt: skip
        raise InputError(f"--noise: {path} is not the JSON of gpnoise fit --json (no kernel and params)")
    params = {name: number_setting(f"--noise {path}", name, value) for name, value in payload["params"].items()}
    from gpnoise.families.motion import MOTIONS

    system = payload.get("system")
    if system is not None and system not in MOTIONS:  # a fit's motion model, never "matrices"
        raise InputError(f"--noise: {path} names an unknown motion model {system!r}")
    return FitFile(path, payload["kernel"], system, params, None)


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
