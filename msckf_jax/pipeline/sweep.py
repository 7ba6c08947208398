"""Sweeps: every input x configuration (x seed, for simulated inputs) of a sweep file run as one
task on Dask distributed, a local cluster by default or an existing one.

A sweep file (YAML, every key checked; relative paths are relative to the file)::

    inputs:
      - path: V1_01_easy            # an ASL folder or a bag (run online) or a track CSV (replay)
        gt: V1_01_easy/gt.csv       # optional; an ASL folder's own ground truth is found anyway
        init: auto                  # optional: gt | static | auto (the command's default)
      - simulate: figure8           # or a simulated flight (a generated trajectory or a
        duration_s: 20              # ground-truth file), replayed from its truth, one per seed
    configs: [../configs/euroc.yaml, tuned.yaml]
    seeds: [0, 1]                   # optional, for simulated inputs (default [0])

Each task is the `run_dataset` or `replay_tracks` of its input and configuration, with its files
in ``DIR/<input>__<config>/``; its row in ``DIR/results.csv`` (and ``results.md``) has the ATE,
the RPE, the wall time, the real-time factor, the resets, and the error of a task that failed
(its traceback in its folder's ``error.log``). A failed task stops nothing; a rerun into the
same ``DIR`` keeps the finished rows and runs the rest. On a remote cluster the workers must
see the input paths and ``DIR`` (a shared file system).

`monte_carlo_on_dask` splits a Monte-Carlo batch over the same kind of cluster.
"""

import contextlib
import csv
import dataclasses
import re
import time
import traceback
from pathlib import Path

import numpy as np

from msckf_jax.config import Config, default_config_path, load_config, load_strict
from msckf_jax.errors import ConfigError
from msckf_jax.pipeline.compilation import cache_dir, enable_compilation_cache
from msckf_jax.pipeline.consistency import (
    MonteCarlo,
    monte_carlo,
    replayed_runs,
    simulated_runs,
)
from msckf_jax.pipeline.runs import replay_tracks, run_dataset
from msckf_jax.sim.trajectory import GENERATED, named_trajectory

INITS = ("gt", "static", "auto")
COLUMNS = ("task", "input", "config", "seed", "ate_rmse_m", "rpe_rmse_m", "wall_s",
           "realtime_factor", "frames", "resets", "init_method", "error")


@dataclasses.dataclass(frozen=True)
class SweepInput:
    """One input of a sweep file: a recording or track file (``path``) or a simulated flight
    (``simulate``: a generated trajectory's name or a ground-truth file, ``duration_s`` s,
    written with the sensors of ``sim_config``, default the shipped EuRoC one)."""

    path: str | None = None
    gt: str | None = None
    init: str | None = None
    name: str | None = None  # the task folders' prefix (default: the file's or trajectory's)
    simulate: str | None = None
    duration_s: float = 20.0
    sim_config: str | None = None


@dataclasses.dataclass(frozen=True)
class SweepFile:
    """A sweep file's contents."""

    inputs: tuple[SweepInput, ...]
    configs: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)


@dataclasses.dataclass(frozen=True)
class Task:
    """One input x configuration (x seed): absolute paths, what the worker runs."""

    name: str  # "<input>__<config>[__seed<k>]", its folder under the sweep's DIR
    input: str
    config: str  # the configuration file
    config_name: str
    path: str | None
    gt: str | None
    init: str | None
    seed: int | None  # simulated inputs only
    simulate: str | None
    duration_s: float
    sim_config: str | None


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "input"


def _stem(path: str) -> str:
    name = Path(path.rstrip("/")).name
    for suffix in (".csv.gz", ".csv", ".bag", ".yaml", ".yml"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name


def load_sweep(path) -> list[Task]:
    """The tasks of a sweep file, in its order (inputs, then configs, then seeds);
    `ConfigError` naming the file for a bad key, a missing file or two equal task names."""
    path = Path(path)
    spec = load_strict(SweepFile, path)
    base = path.parent

    def resolve(p: str | None) -> str | None:
        return None if p is None else str((base / p).resolve())

    if not spec.inputs or not spec.configs:
        raise ConfigError(f"{path}: a sweep needs at least one input and one config")
    for k, c in enumerate(spec.configs):
        if not (base / c).is_file():
            raise ConfigError(f"{path}: configs[{k}]: no such file: {c}")
    tasks = []
    for i, item in enumerate(spec.inputs):
        where = f"{path}: inputs[{i}]"
        if (item.path is None) == (item.simulate is None):
            raise ConfigError(f"{where}: give exactly one of 'path' and 'simulate'")
        if item.init is not None and item.init not in INITS:
            raise ConfigError(f"{where}: init '{item.init}' is not one of {', '.join(INITS)}")
        if item.path is not None and not (base / item.path).exists():
            raise ConfigError(f"{where}: no such file or folder: {item.path}")
        label = _slug(item.name or _stem(item.path or item.simulate))
        seeds = spec.seeds if item.simulate is not None else (None,)
        for c in spec.configs:
            for seed in seeds:
                name = f"{label}__{_slug(_stem(c))}" + ("" if seed is None else f"__seed{seed}")
                simulated = (item.simulate if item.simulate in GENERATED
                             else resolve(item.simulate))
                tasks.append(Task(name, label, resolve(c), _stem(c), resolve(item.path),
                                  resolve(item.gt), item.init, seed, simulated,
                                  item.duration_s, resolve(item.sim_config)))
    names = [t.name for t in tasks]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"{path}: two tasks named {twice[0]}: give the inputs distinct 'name's"
                          " (or the configs distinct file names)")
    return tasks


def _simulated(task: Task, out: Path):
    """The task's simulated flight written to ``out`` as tracks.csv and groundtruth.csv."""
    from msckf_jax.sim.sequence import simulate
    from msckf_jax.sim.writers import write_groundtruth_csv, write_tracks_csv

    config = load_config(task.sim_config or default_config_path())
    traj = named_trajectory(task.simulate, task.duration_s, config.camera.R_bc)
    sim = simulate(traj, config, seed=task.seed, duration_s=task.duration_s)
    out.mkdir(parents=True, exist_ok=True)
    write_tracks_csv(out / "tracks.csv", sim, config.camera)
    write_groundtruth_csv(out / "groundtruth.csv", sim.truth, sim.epoch_ns)
    return out / "tracks.csv", out / "groundtruth.csv"


def execute_task(task: Task, out_dir):
    """The `Run` of ``task`` with its files in ``out_dir``: what the single ``run`` or
    ``replay`` command does with the same input, configuration and ``--init``."""
    out = Path(out_dir)
    if task.simulate is not None:
        tracks, gt = _simulated(task, out)
        return replay_tracks(tracks, task.config, gt, task.init, out, False)
    path = Path(task.path)
    if path.suffix in (".gz", ".csv"):
        return replay_tracks(path, task.config, task.gt, task.init, out, False)
    return run_dataset(path, task.config, task.gt, task.init, out, False)


def empty_row(task: Task) -> dict:
    """A results row that names ``task`` and has no figures yet."""
    row = dict.fromkeys(COLUMNS, "")
    row.update(task=task.name, input=task.input, config=task.config_name,
               seed="" if task.seed is None else task.seed)
    return row


def run_task(task: Task, out_root, cache: bool = False) -> dict:
    """``task`` run into ``out_root/<task.name>``: its results row. Never raises: an error is
    the row's ``error`` (type and message) and its traceback is ``error.log``. ``cache``: use the
    persistent compilation cache, in the worker's `cache_dir` (its ``$MSCKF_JAX_CACHE_DIR``,
    else its user's cache folder)."""
    if cache:
        enable_compilation_cache(cache_dir())
    out = Path(out_root) / task.name
    row = empty_row(task)
    started = time.perf_counter()
    try:
        run = execute_task(task, out)
        m = run.metrics
        row.update(frames=m["frames"], realtime_factor=m["realtime_factor"],
                   resets=m["divergence_resets"], init_method=m["init_method"])
        row.update({k: m[k] for k in ("ate_rmse_m", "rpe_rmse_m") if m.get(k) is not None})
    except Exception as err:  # noqa: BLE001 (a failed task is its row, the sweep goes on)
        row["error"] = f"{type(err).__name__}: {err}".replace("\n", " ")
        out.mkdir(parents=True, exist_ok=True)
        (out / "error.log").write_text(traceback.format_exc())
    row["wall_s"] = round(time.perf_counter() - started, 2)
    return row


def read_results(path) -> dict:
    """The rows of a ``results.csv`` by task name (empty when there is none)."""
    path = Path(path)
    if not path.is_file():
        return {}
    with path.open(newline="") as f:
        return {row["task"]: row for row in csv.DictReader(f)}


def write_results(rows: list[dict], out_dir) -> None:
    """``DIR/results.csv`` (one row per task, `COLUMNS`) and the same as ``DIR/results.md``."""
    out = Path(out_dir)
    with (out / "results.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(str(r[c]) for c in COLUMNS) + " |" for r in rows]
    (out / "results.md").write_text("\n".join(lines) + "\n")


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None):
    """A Dask client of the cluster at ``scheduler``, else of a new local cluster of
    ``workers`` single-threaded worker processes, closed on leaving."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler) as client:
            yield client
        return
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        yield client


def sweep(tasks: list[Task], out_dir, workers: int = 2, scheduler: str | None = None,
          cache: bool = False, on_row=None) -> list[dict]:
    """Every task of ``tasks`` not already finished in ``DIR/results.csv`` run on Dask (see
    `dask_client`), the results rewritten as each ends; the rows in ``tasks``' order. ``cache``:
    the workers use the compilation cache (`run_task`); ``on_row``: called with each new row
    (progress). A task whose worker dies is reported in its row."""
    from distributed import as_completed

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = {name: row for name, row in read_results(out / "results.csv").items()
            if not row["error"]}
    names = [t.name for t in tasks]
    todo = [t for t in tasks if t.name not in rows]

    def save():
        write_results([rows[n] for n in names if n in rows], out)

    if todo:
        with dask_client(workers, scheduler) as client:
            futures = {client.submit(run_task, t, str(out.resolve()), cache, pure=False,
                                     key=f"msckf-{t.name}-{time.time_ns()}"): t for t in todo}
            for future in as_completed(futures):
                task = futures[future]
                try:
                    row = future.result()
                except Exception as err:  # noqa: BLE001 (a worker lost: the task's row)
                    row = {**empty_row(task), "error": f"{type(err).__name__}: {err}"}
                rows[task.name] = row
                save()
                if on_row is not None:
                    on_row(row)
    save()
    return [rows[n] for n in names]


def monte_carlo_on_dask(config: Config, runs: int, duration_s: float, seed: int = 0,
                        workers: int = 2, scheduler: str | None = None, noise=None,
                        cache: bool = False) -> MonteCarlo:
    """`batch_monte_carlo` with its runs split over the processes of a Dask cluster (see
    `dask_client`; one `replay_batch` per worker): the CPU's way to use several cores for a
    Monte-Carlo batch (`replay_batch` runs a CPU's runs one after another). The runs are
    simulated here, so the statistics equal `batch_monte_carlo`'s."""
    sims, starts = simulated_runs(config, runs, duration_s, seed)
    with dask_client(workers, scheduler) as client:
        count = len(client.scheduler_info()["workers"]) if scheduler else workers
        chunks = [c for c in np.array_split(np.arange(runs), max(count, 1)) if len(c)]
        futures = [client.submit(_replayed_chunk, [sims[i] for i in c], [starts[i] for i in c],
                                 config, noise, cache, pure=False) for c in chunks]
        parts = client.gather(futures)
    return monte_carlo(*(np.concatenate(x) for x in zip(*parts)))


def _replayed_chunk(sims, starts, config, noise, cache: bool):
    if cache:
        enable_compilation_cache(cache_dir())
    return replayed_runs(sims, starts, config, noise)
