"""``gpnoise fuse``: several sensors, one CSV each, named in a configuration's ``[sensor.NAME]`` sections.

A TOML or JSON file with [system] (a motion model over ``axes`` position axes, or matrices), [filter] (``method``)
and one [sensor.NAME] per stream: ``file`` (a CSV: t and one column per measured axis, relative to the
configuration's folder), ``axes`` (the position axes its columns measure, default 0, 1, ...; ``H`` instead for the
"matrices" model), ``kernel`` and exactly that family's parameters. Parsed once into a system and Sensors; the
command filters them with :func:`gpnoise.fuse` (``--fit``: first :func:`gpnoise.fit_fused`, the parameters as the
starting point) and writes t, the state means and covariances at the union of the sensors' times.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gpnoise._io import refuse_clobbering
from gpnoise.apps.cli.config import check_keys, filter_system, noise_kernel, read_config
from gpnoise.errors import InputError

__all__ = ["FUSE_METHODS", "SENSOR_KEYS", "fuse_command", "fusion_problem"]

#: The [filter] methods of ``gpnoise fuse`` (the nonlinear ones need a Python h: not in a configuration file).
FUSE_METHODS = ("augmented", "kalman")

#: What a [sensor.NAME] section takes besides ``kernel`` and exactly that family's parameters.
SENSOR_KEYS = ("file", "axes", "H")


def fusion_problem(path: str) -> tuple[object, list, list[str], str, list[Path]]:
    """The configuration at ``path`` parsed once: (system, sensors, the state's names, the [filter] method, the
    sensors' files)."""
    import numpy as np

    from gpnoise.apps.cli.commands import observed_series
    from gpnoise.filters.fusion import Sensor

    config = read_config(path, ("system", "filter", "sensor"))
    filter_settings = dict(config.get("filter", {}))
    check_keys("filter", filter_settings, ("method",))
    method = filter_settings.get("method", "augmented")
    if method not in FUSE_METHODS:
        raise InputError(f"filter: method must be one of {', '.join(FUSE_METHODS)}, got {method!r}")
    sections = config.get("sensor", {})
    if not sections:
        raise InputError(f"{path}: no [sensor.NAME] section; give one per sensor (file, axes, kernel, parameters)")
    system_settings = dict(config.get("system", {}))
    model = system_settings.get("model", "constant_velocity")
    folder = Path(path).parent
    read = {}
    for name, settings in sections.items():
        where = f"sensor.{name}"
        if not isinstance(settings, dict):
            raise InputError(f"{path}: [{where}] must be a table of settings")
        if "file" not in settings or not isinstance(settings["file"], str):
            raise InputError(f"{where}: file must name the sensor's CSV (t and one column per axis)")
        file = folder / settings["file"]
        read[name] = (settings, file, observed_series(str(file), every_column=False))
    axes = _position_axes(system_settings, read, model)
    first = np.zeros(axes)
    firsts = np.full(axes, np.inf)
    sensors, files = [], []
    for name, (settings, file, series) in read.items():
        where = f"sensor.{name}"
        try:  # the kernel and exactly its family's parameters
            noise_settings = {key: value for key, value in settings.items() if key not in SENSOR_KEYS}
            _, kernel = noise_kernel(noise_settings, series.v.shape[1])
        except InputError as error:
            raise InputError(f"{where}: {str(error).removeprefix('noise: ')}") from None
        if model != "matrices":
            measured = _measured_axes(where, settings.get("axes"), series.v.shape[1], axes)
            for column, axis in enumerate(measured):  # the state starts at the earliest report of each axis
                seen = np.flatnonzero(~np.isnan(series.v[:, column]))
                if seen.size and series.t[seen[0]] < firsts[axis]:
                    firsts[axis], first[axis] = series.t[seen[0]], series.v[seen[0], column]
            settings = {**settings, "_axes": measured}
        elif "axes" in settings:
            raise InputError(f"{where}: axes goes with a motion model; the 'matrices' model takes H per sensor")
        read[name] = (settings, file, series, kernel)
    system, names = filter_system({key: value for key, value in system_settings.items() if key != "axes"}, axes, first)
    order = len(names) // axes if model != "matrices" else 1
    for name, (settings, file, series, kernel) in read.items():
        where = f"sensor.{name}"
        if model == "matrices":
            if "H" not in settings:
                raise InputError(f"{where}: the 'matrices' model needs H, the rows this sensor measures")
            H = settings["H"]
        else:
            H = np.zeros((series.v.shape[1], len(names)))
            H[np.arange(series.v.shape[1]), np.array(settings["_axes"]) * order] = 1.0
        try:
            sensors.append(Sensor(name, series.t, series.v, H=H, noise=kernel))
        except InputError as error:
            raise InputError(f"{where} ({file}): {error}") from None
        files.append(file)
    return system, sensors, names, method, files


def _position_axes(settings: dict, read: dict, model: str) -> int:
    """[system] axes (the motion model's position axes); default one more than the highest axis any sensor's
    ``axes`` names (or its columns, when it names none)."""
    if model == "matrices":
        return 1
    if "axes" in settings:
        axes = settings["axes"]
        if isinstance(axes, bool) or not isinstance(axes, int) or axes < 1:
            raise InputError(f"system: axes must be a positive integer (the position axes), got {axes!r}")
        return axes
    most = 1
    for sensor_settings, _, series in read.values():
        given = sensor_settings.get("axes")
        named = [axis for axis in given if isinstance(axis, int)] if isinstance(given, list) else []
        most = max(most, max(named) + 1 if named else series.v.shape[1])
    return most


def _measured_axes(where: str, given, columns: int, axes: int) -> list[int]:
    if given is None:
        given = list(range(columns))
    if not isinstance(given, list) or len(given) != columns:
        raise InputError(f"{where}: axes must list the position axis of each of its {columns} column(s), got "
                         f"{given!r}")  # fmt: skip
    for axis in given:
        if isinstance(axis, bool) or not isinstance(axis, int) or not 0 <= axis < axes:
            raise InputError(f"{where}: axes must be integers from 0 to {axes - 1} (the system's axes), got {axis!r}")
    return list(given)


def fuse_command(args: argparse.Namespace) -> int:
    import numpy as np

    from gpnoise.data.noise_csv import write_table
    from gpnoise.filters.fusion import fuse

    system, sensors, names, method, files = fusion_problem(args.config)
    output = refuse_clobbering(args.output, [args.config, *files], "-o")
    method = args.method or method
    if args.fit:
        from gpnoise.fit.fused import fit_fused

        fit = fit_fused(system, sensors, restarts=args.restarts)
        for sensor in fit.sensors:
            params = ", ".join(f"{key} {value:.6g}" for key, value in fit.params[sensor.name].items())
            print(f"gpnoise fuse: fitted {sensor.name}: {fit.families[sensor.name]} {params}", file=sys.stderr)
        print(f"gpnoise fuse: fit log-likelihood {fit.log_likelihood:.3f} ({fit.evaluations} evaluations"
              f"{'' if fit.converged else ', not converged: ' + fit.message})", file=sys.stderr)  # fmt: skip
        sensors = list(fit.sensors)
    result = fuse(system, sensors, method=method)
    upper = np.triu_indices(len(names))
    header = ["t", *names, *(f"cov_{names[i]}_{names[j]}" for i in range(len(names)) for j in range(i, len(names)))]
    write_table(output, header, iter([np.column_stack([result.t, result.mean, result.cov[:, upper[0], upper[1]]])]))
    for sensor in sensors:
        nis = result.sensors[sensor.name].nis
        seen = np.isfinite(nis)
        shown = f"mean NIS {np.mean(nis[seen]):.3f} (chi^2({sensor.dim}) mean {sensor.dim} when calibrated)" if (
            seen.any()) else "no reports"  # fmt: skip
        print(f"gpnoise fuse: sensor {sensor.name}: {int(seen.sum())} reports, {shown}", file=sys.stderr)
    print(f"gpnoise fuse: {method} filter, {len(sensors)} sensors, {result.t.size} times, log-likelihood "
          f"{result.log_likelihood:.3f}; wrote {args.output}", file=sys.stderr)  # fmt: skip
    return 0
