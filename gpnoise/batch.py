"""Many sequences: one fit per item x kernel family, on Dask (or in this process).

:func:`fit_many` reads each item (a noise CSV, or a named (t, v) pair) in the calling process,
sends one task per item x family to a ``dask.distributed`` cluster and collects one table row
per task. Reading on the caller means the workers need no shared file system: a task carries
its series (T x m floats). Each task is a pure function of its inputs and a seed derived from
(seed, item, family), so a run on any cluster, in any order, resumed or not, gives the same
numbers as the serial loop.

Failures stay in their row: a file that does not parse, an all-NaN series or a fit that raises
gives a row whose ``error`` says why, and every other row completes. A worker that dies
mid-task (out of memory, killed) is Dask's to handle: the scheduler reruns its tasks elsewhere
(``distributed.scheduler.allowed-failures``, 3 by default).
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gpnoise._io import write_atomically
from gpnoise.data.noise_csv import read_noise_csv
from gpnoise.errors import InputError
from gpnoise.families.registry import family
from gpnoise.fit.likelihood import check_series

__all__ = ["BATCH_METHODS", "LEAD_COLUMNS", "TAIL_COLUMNS", "Item", "columns_for", "fit_many", "fit_one",
           "items_from_patterns", "kernel_names", "load_item", "load_items", "read_results", "task_seed"]  # fmt: skip

#: What fit_many can run per task.
BATCH_METHODS = ("ml2", "nuts")
#: Result columns before the parameters, and after them.
LEAD_COLUMNS = ["item", "kernel", "system", "method", "seed"]
TAIL_COLUMNS = [
    "log_likelihood",
    "elpd_loo",
    "elpd_loo_se",
    "converged",
    "r_hat_max",
    "ess_bulk_min",
    "divergences",
    "wall_time",
    "warnings",
    "error",
]


class Item(NamedTuple):
    """One sequence: name, t (T,), v (T, m); ``error`` is non-empty when it could not be read."""

    name: str
    t: np.ndarray | None
    v: np.ndarray | None
    error: str = ""


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    return text if isinstance(error, InputError) else f"{type(error).__name__}: {text}"


def load_item(entry: object) -> Item:
    """An item from a CSV path, a (name, t, v) triple or a (name, (t, v)) pair; read errors kept in ``error``."""
    if isinstance(entry, (str, os.PathLike)):
        name = str(entry)
        try:
            series = read_noise_csv(entry)
            v, t = check_series(series.v, series.t)
        except (InputError, OSError, UnicodeError) as error:
            return Item(name, None, None, _one_line(error))
        return Item(name, t, v)
    if isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[1], tuple) and len(entry[1]) == 2:
        entry = (entry[0], *entry[1])
    if not (isinstance(entry, tuple) and len(entry) == 3 and isinstance(entry[0], str)):
        raise InputError(f"items: expected CSV paths or (name, t, v) triples, got {type(entry).__name__}")
    name, t, v = entry
    try:
        v, t = check_series(v, t)
    except InputError as error:
        return Item(name, None, None, f"{name}: {error}")
    return Item(name, t, v)


def load_items(items: object) -> list[Item]:
    """Items from a list (paths, triples) or a mapping name -> (t, v); names must be unique."""
    entries = [(name, pair) for name, pair in items.items()] if isinstance(items, Mapping) else list(items)
    if not entries:
        raise InputError("items: no items given")
    loaded = [load_item(entry) for entry in entries]
    names = [item.name for item in loaded]
    duplicate = next((name for name in names if names.count(name) > 1), None)
    if duplicate is not None:
        raise InputError(f"items: the name {duplicate!r} appears more than once")
    return loaded


def task_seed(seed: int, item: str, kernel: str) -> int:
    """A seed that depends only on (seed, item, kernel): the same row in any order, resumed or not."""
    digest = hashlib.sha256(f"{seed}\0{item}\0{kernel}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def fit_one(item: Item, kernel: str, method: str, settings: Mapping, seed: int) -> dict:
    """One table row: the fit of ``kernel`` to ``item`` by ``method``; any failure becomes the ``error`` cell."""
    system = settings.get("system")
    row = {"item": item.name, "kernel": kernel, "system": system or "", "method": method, "seed": seed,
           "error": item.error}  # fmt: skip
    start = time.perf_counter()
    caught: list[warnings.WarningMessage] = []
    if not item.error:
        # Warnings go into the row, the same on a worker as here (where a caller may turn them into errors).
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                fitted = _ml2_row(item, kernel, system) if method == "ml2" else _nuts_row(item, kernel, settings, seed)
                row.update(fitted)
            except Exception as error:  # one bad series must not stop the others: its row says why
                row["error"] = _one_line(error)
    row["wall_time"] = time.perf_counter() - start
    row["warnings"] = "; ".join(dict.fromkeys(" ".join(str(w.message).split()) for w in caught))
    return row


def _ml2_row(item: Item, kernel: str, system: str | None = None) -> dict:
    from gpnoise.fit.ml2 import fit_ml2

    fit = fit_ml2(item.v, item.t, kernel, system=system)
    return {**fit.params, "log_likelihood": fit.log_likelihood, "converged": bool(fit.converged)}


def _nuts_row(item: Item, kernel: str, settings: Mapping, seed: int) -> dict:
    import logging

    import arviz as az

    from gpnoise.fit.likelihood import family_log_likelihood
    from gpnoise.fit.posterior import fit_posterior

    logging.getLogger("pymc").setLevel(logging.WARNING)
    fam = family(kernel, settings.get("system"), dims=item.v.shape[1])
    # One core per task: the parallelism is across tasks (and Dask's worker processes are daemons,
    # which may not start PyMC's chain processes).
    sampler = {key: value for key, value in settings.items() if key != "system"}
    tree = fit_posterior(item.v, item.t, fam, random_seed=seed, cores=1, **sampler)
    posterior = tree["posterior"].to_dataset()
    means = {name: float(posterior[name].mean()) for name in fam.param_names}
    loo = az.loo(tree)
    rhat = az.rhat(tree, var_names=list(fam.param_names))
    ess = az.ess(tree, var_names=list(fam.param_names))
    at_mean = np.array([means[name] for name in fam.param_names])
    return {
        **means,
        "log_likelihood": float(family_log_likelihood(fam, at_mean, item.t, item.v, with_grad=False)[0]),
        "elpd_loo": float(loo.elpd),
        "elpd_loo_se": float(loo.se),
        "r_hat_max": max(float(rhat[name]) for name in fam.param_names),
        "ess_bulk_min": min(float(ess[name]) for name in fam.param_names),
        "divergences": int(tree["sample_stats"]["diverging"].sum()),
    }


def columns_for(kernels: Sequence[str], system: str | None = None, dims: Sequence[int] = (1,)) -> list[str]:
    """The table's columns: lead, every family's parameters over the items' numbers of axes ``dims`` (first
    appearance order), tail."""
    params: list[str] = []
    for kernel in kernels:
        for count in dims:
            try:
                names = family(kernel, system, dims=count).param_names
            except InputError:  # a family an item cannot take (icm: on one axis): that item's row says why
                continue
            params += [name for name in names if name not in params]
    return [*LEAD_COLUMNS, *params, *TAIL_COLUMNS]


def _check_address(address: str) -> None:
    """InputError unless ``address`` parses as Dask parses a scheduler's (a TCP or TLS one with its port), checked
    before a Client is made: a Client made on an address Dask cannot parse is left half-started, with dask's
    default scheduler set to it and a 20 s close when it is collected."""
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    try:
        scheme, location = parse_address(address)
        get_backend(scheme)  # a scheme Dask knows
        if scheme in ("tcp", "tls", "ws", "wss"):
            parse_host_port(location)
    except ValueError as error:
        raise InputError(f"scheduler: {address!r} is not a scheduler address like tcp://host:8786 "
                         f"({_one_line(error)})") from None  # fmt: skip


def _client_for(client: object):
    """(client, what to close: "cluster", "client" or None); from "local" / "local:N" / None (a LocalCluster
    with one worker per core), an address (a Client of ours on that scheduler) or a Client (the caller's)."""
    from distributed import Client, LocalCluster

    if isinstance(client, Client):
        return client, None
    if client is None or (isinstance(client, str) and (client == "local" or client.startswith("local:"))):
        workers = os.cpu_count() or 1
        if isinstance(client, str) and client.startswith("local:"):
            text = client.partition(":")[2]
            if not text.isdigit() or int(text) < 1:
                raise InputError(f"scheduler: expected local:N with N a positive integer, got {client!r}")
            workers = int(text)
        # No dashboard; the scheduler's HTTP server (metrics) on a free port rather than 8787, which a second
        # cluster on the machine (another process's fit_many) would find taken, with a warning.
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=None,
                               scheduler_kwargs={"dashboard_address": ":0"})  # fmt: skip
        return Client(cluster), "cluster"
    if isinstance(client, str) and "://" in client:
        _check_address(client)
        try:
            return Client(client, timeout="10s"), "client"
        except (OSError, TimeoutError) as error:
            raise InputError(f"scheduler: cannot reach {client}: {_one_line(error)}") from None
    raise InputError(f"scheduler: expected None, 'serial', 'local[:N]', an address like tcp://host:8786 or a Client, "
                     f"got {client!r}")  # fmt: skip


def kernel_names(kernels: Sequence[str] | str, system: str | None = None, axes: str | None = None) -> list[str]:
    """The canonical family names of a fit-many list (or one comma-separated string), with ``axes="scaled"`` each
    family's scaled model; InputError for a bad one. (A per-axis family's axes are each item's, known later.)"""
    names = [name.strip() for name in kernels.split(",")] if isinstance(kernels, str) else list(kernels)
    if not names or not all(names):
        raise InputError(f"kernels: expected comma-separated family names, got {kernels!r}")
    return [family(name, system, axes, dims=2).name for name in names]


def read_results(path: str | os.PathLike) -> list[dict]:
    """Rows of an earlier fit_many output (strings as written); [] when the file does not exist."""
    target = Path(path)
    if not target.exists():
        return []
    not_table = InputError(f"-o: {path} exists but is not a fit-many table (no item, kernel, error columns); "
                           "choose another output or remove it")  # fmt: skip
    try:
        with open(target, newline="", encoding="utf-8") as stream:
            reader = csv.DictReader(stream)
            if reader.fieldnames is None or not {"item", "kernel", "error"} <= set(reader.fieldnames):
                raise not_table
            return list(reader)
    except (UnicodeDecodeError, csv.Error):  # binary bytes, a NUL, a broken quote: not a table this wrote
        raise not_table from None
    except OSError as error:
        raise InputError(f"-o: cannot read {path}: {error.strerror or error}") from None


def _write_results(path: str | os.PathLike, rows: list[dict], columns: list[str]) -> None:
    extra = [key for row in rows for key in row if key not in columns]
    header = columns + sorted(set(extra), key=extra.index)

    def write(stream) -> None:
        writer = csv.DictWriter(stream, fieldnames=header, restval="", lineterminator="\n")
        writer.writeheader()
        writer.writerows({key: _cell(value) for key, value in row.items()} for row in rows)

    write_atomically(path, write, "-o")


def _cell(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else str(value)
    return repr(value) if isinstance(value, float) else value


def fit_many(
    items: object,
    kernels: Sequence[str] | str,
    method: str = "ml2",
    client: object = None,
    output: str | os.PathLike | None = None,
    random_seed: int = 0,
    draws: int = 1000,
    tune: int = 1000,
    chains: int = 4,
    progress: Callable[[int, int, dict], None] | None = None,
    system: str | None = None,
    axes: str | None = None,
    sampler: str = "pymc",
):
    """Fit every kernel family to every item, in parallel on a Dask cluster.

    Parameters
    ----------
    items : list or mapping
        Noise-CSV paths and/or (name, t, v) triples, or a mapping name -> (t, v).
    kernels : family names (or one comma-separated string), e.g. ["exponential+white", "matern32+white"]
    method : "ml2" (ML-II point fits) or "nuts" (posteriors; ``draws``, ``tune``, ``chains`` per fit,
        chains run one after another inside a task)
    client : None (a ``LocalCluster`` with one single-threaded worker per core, closed at the end),
        "local:N" (N workers), a scheduler address "tcp://host:8786", a ``distributed.Client``,
        or "serial" (this process, no Dask: the reference loop)
    output : CSV path. Rows already there without an error are kept and not refitted (a rerun
        resumes; error rows are retried); the file is rewritten atomically after every finished
        task, so an interrupted run loses nothing that finished.
    random_seed : base seed; each task's seed is :func:`task_seed` (seed, item, kernel)
    progress : called as ``progress(done, total, row)`` after each task
    system : "random_walk", "constant_velocity" or "constant_acceleration": the items are measurements
        of that motion model and each fit is over the noise's and the motion's parameters together
        (see :func:`gpnoise.fit_ml2`); the parameter columns then include its intensity
    axes : "shared" (default) or "scaled": every family's scaled model, a variance and white variance per axis
        (the columns variance_0, ... over the items' axes)
    sampler : "pymc" or "nutpie", the NUTS implementation (:func:`gpnoise.fit_posterior`)

    Returns
    -------
    pandas.DataFrame
        One row per item x kernel, in input order: item, kernel, method, seed, the parameters
        (ML-II optimum, or posterior means for NUTS; empty where the family lacks one),
        log_likelihood (at those parameters), elpd_loo and elpd_loo_se (NUTS: PSIS-LOO of the
        one-step predictive terms), converged (ML-II), r_hat_max, ess_bulk_min, divergences
        (NUTS), wall_time (s, inside the task), warnings (what the fit warned, "; "-separated)
        and error ("" when the fit worked).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential
    >>> t = np.arange(200.0)
    >>> items = [(f"run{i}", t, gpnoise.simulate.noise(Exponential(1.0, 5.0), t, rng=i)) for i in range(2)]
    >>> table = gpnoise.fit_many(items, ["white", "exponential"], client="serial")  # a Dask client in real use
    >>> table[["item", "kernel", "error"]].values.tolist()
    [['run0', 'white', ''], ['run0', 'exponential', ''], ['run1', 'white', ''], ['run1', 'exponential', '']]
    """
    import pandas as pd

    if method not in BATCH_METHODS:
        raise InputError(f"method: expected one of {', '.join(BATCH_METHODS)}, got {method!r}")
    names = kernel_names(kernels, system, axes)
    if sampler not in ("pymc", "nutpie"):
        raise InputError(f"sampler: expected 'pymc' or 'nutpie', got {sampler!r}")
    for label, value in (("draws", draws), ("tune", tune), ("chains", chains)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (0 if label == "tune" else 1):
            raise InputError(f"{label}: expected a positive integer, got {value!r}")
    loaded = load_items(items)
    settings = {"draws": draws, "tune": tune, "chains": chains, "sampler": sampler} if method == "nuts" else {}
    if system is not None:
        settings["system"] = system
    columns = columns_for(names, system, sorted({item.v.shape[1] for item in loaded if not item.error}) or [1])
    previous = read_results(output) if output is not None else []
    finished = {(row["item"], row["kernel"], row.get("system", ""), row.get("method", method)): row
                for row in previous if not row["error"]}  # fmt: skip
    rows: dict[tuple[str, str], dict] = {}
    todo, unreadable = [], []
    for item in loaded:
        for kernel in names:
            seed = task_seed(random_seed, item.name, kernel)
            key = (item.name, kernel, system or "", method)
            if key in finished:
                rows[item.name, kernel] = finished[key]
            elif item.error:  # nothing to send: the row is known here
                unreadable.append(fit_one(item, kernel, method, settings, seed))
            else:
                todo.append((item, kernel, seed))
    wanted = {(item.name, kernel) for item in loaded for kernel in names}
    kept = [row for row in previous if (row["item"], row["kernel"]) not in wanted]  # other items' rows stay
    total, done = len(loaded) * len(names), len(rows)

    def record(row: dict) -> None:
        nonlocal done
        rows[row["item"], row["kernel"]] = row
        done += 1
        if output is not None:
            _write_results(output, kept + list(rows.values()), columns)
        if progress is not None:
            progress(done, total, row)

    for row in unreadable:
        record(row)
    if client == "serial":
        for item, kernel, seed in todo:
            record(fit_one(item, kernel, method, settings, seed))
    elif todo:
        _run_on_dask(client, todo, method, settings, record)
    table = pd.DataFrame([rows[item.name, kernel] for item in loaded for kernel in names])
    table = table.reindex(columns=columns + [c for c in table.columns if c not in columns])
    # Rows read back from a resumed file hold text: the numbers as numbers again.
    for name in columns[len(LEAD_COLUMNS) : -2]:
        if name == "converged":
            table[name] = table[name].map({"True": True, "False": False, True: True, False: False})
        else:
            table[name] = pd.to_numeric(table[name].replace("", None), errors="coerce").astype(float)
    table["error"] = table["error"].fillna("")
    table["warnings"] = table["warnings"].fillna("")
    table["seed"] = table["seed"].astype(int)
    return table


def _run_on_dask(client: object, todo: list, method: str, settings: Mapping, record: Callable[[dict], None]) -> None:
    from distributed import as_completed

    client, owned = _client_for(client)
    try:
        futures = [
            client.submit(fit_one, item, kernel, method, dict(settings), seed, pure=False, key=f"fit-{i}-{seed}")
            for i, (item, kernel, seed) in enumerate(todo)
        ]
        task_of = {future.key: task for future, task in zip(futures, todo, strict=True)}
        for future in as_completed(futures):
            try:
                row = future.result()
            except Exception as error:  # the scheduler gave up (KilledWorker after its retries)
                item, kernel, seed = task_of[future.key]
                row = {"item": item.name, "kernel": kernel, "system": settings.get("system") or "", "method": method,
                       "seed": seed,
                       "error": f"lost on the cluster: {_one_line(error)}", "wall_time": float("nan")}  # fmt: skip
            record(row)
            future.release()
    finally:
        if owned == "cluster":  # ours: workers, then scheduler, then this client (no heartbeat errors)
            client.shutdown()
        elif owned == "client":
            client.close()


def items_from_patterns(patterns: Iterable[str]) -> list[str]:
    """CSV paths from shell-style patterns (sorted within each pattern, duplicates dropped)."""
    import glob

    paths: list[str] = []
    for pattern in patterns:
        matches = sorted(glob.glob(pattern)) if glob.has_magic(pattern) else [pattern]
        if not matches:
            raise InputError(f"items: the pattern {pattern!r} matches no file")
        paths += [path for path in matches if path not in paths]
    return paths
