"""Parameter sweeps of a method: ``bopdist sweep --method corr2distrib --grid paper``.

Every configuration is a full ``bopdist eval`` run (harness.run_evaluation) in its own folder
``OUT/<name>/`` (predictions, metrics, timing, cache: each configuration is kept and resumes on
its own), and ``OUT/sweep.json`` / ``OUT/sweep.csv`` collect one row per configuration.

Grids (the Corr2Distrib paper, Table III): ``paper`` varies one parameter at a time around the
defaults (k ∈ {3, 4, 5, 6}, τ_corr ∈ {0.60, 0.65, 0.70, 0.75, 0.80}, τ_dens ∈ {5, 10, 15, 20},
τ_score ∈ {0.80, 0.85, 0.90, 0.95}: 14 configurations), ``full`` is their product (320).

The first configuration (the defaults) runs alone first, so the method's per-crop cache (for
Corr2Distrib: stage 1, the network, and stage 2, the correspondences at the default τ_corr) is
filled once; the others then run in parallel and only redo the stages that depend on the parameters. Executors: ``process`` (a pool of spawned processes on
this machine), ``serial``, or ``ray`` (Ray's task API: ``ray.init(address)`` joins a cluster, no
address starts a local one; the folders must be on storage the workers share).
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import os
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

from bopdist_eval.io import (DataFileError, DataFileWarning, atomic_write_json, atomic_write_text, read_json,
                             remove_stale_temporaries)

#: The paper's values per parameter (Table III) and the defaults they vary around.
PAPER_VALUES = {"k": [3, 4, 5, 6], "tau_corr": [0.60, 0.65, 0.70, 0.75, 0.80], "tau_dens": [5, 10, 15, 20],
                "tau_score": [0.80, 0.85, 0.90, 0.95]}
DEFAULTS = {"k": 4, "tau_corr": 0.65, "tau_dens": 10, "tau_score": 0.9}
EXECUTORS = ("process", "serial", "ray")


def grid_configurations(grid: str, values: dict | None = None, defaults: dict | None = None) -> list[dict]:
    """The configurations of a grid ("paper": one parameter at a time; "full": the product), the
    defaults first, without duplicates."""
    values = PAPER_VALUES if values is None else values
    defaults = DEFAULTS if defaults is None else defaults
    if grid == "paper":
        configs = [dict(defaults)]
        for name, options in values.items():
            configs += [{**defaults, name: value} for value in options if value != defaults[name]]
    elif grid == "full":
        names = list(values)
        configs = [dict(zip(names, combo)) for combo in itertools.product(*(values[n] for n in names))]
        configs.sort(key=lambda c: c != defaults)  # the defaults first
    else:
        raise ValueError(f"unknown grid {grid!r} (choose paper or full)")
    return configs


def configuration_name(config: dict) -> str:
    """A folder name: ``k=4_tau_corr=0.65_tau_dens=10_tau_score=0.9``."""
    return "_".join(f"{key}={value:g}" if isinstance(value, float) else f"{key}={value}"
                    for key, value in config.items())


@dataclass(frozen=True)
class SweepTask:
    """One configuration to run; everything a worker process needs (plain data)."""

    method: str
    params: dict
    bop_path: str
    dataset: str
    split: str
    model_type: str | None
    out_dir: str
    harness: dict


def run_task(task: SweepTask) -> dict:
    """Run one configuration (in any process) and return its row."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from bopdist_eval.data.datasets import BopDataset
    from bopdist_eval.evaluate.distribution import DistributionParams
    from bopdist_eval.evaluate.harness import EvalParams, method_instance, run_evaluation

    dataset = BopDataset(task.bop_path, task.dataset, task.split, model_type=task.model_type)
    harness = dict(task.harness)
    harness["distribution"] = DistributionParams(**harness["distribution"])
    try:
        method = method_instance(task.method, dict(task.params))
    except TypeError as error:  # a method without the grid's parameters: one line, not a traceback
        raise DataFileError(f"--method {task.method}: {error} (a sweep sets {', '.join(DEFAULTS)})") from None
    summary = run_evaluation(method, dataset, task.out_dir, EvalParams(**harness), progress=False)
    timing = read_json(Path(task.out_dir) / "timing.json")
    return {"P_MPD": summary.distrib["mpd"]["P"], "R_MPD": summary.distrib["mpd"]["R"],
            "P_MSD": summary.distrib["msd"]["P"], "R_MSD": summary.distrib["msd"]["R"],
            "AR_MSPD": summary.single["mspd"]["AR"], "AR_MSSD": summary.single["mssd"]["AR"],
            "rank_score": summary.distrib.get("rank_score"), "hypotheses": summary.hypotheses,
            "seconds_per_crop": timing["seconds_per_crop"], "stages_per_crop": timing["stages_per_crop"],
            "gt": summary.gt}


def check_sweep_folder(sweep_path: Path, header: dict) -> None:
    """Refuse a folder whose sweep.json names another sweep (DataFileError). An unreadable sweep.json
    (cut short, garbled, not an object) is rewritten from the configurations' own folders, each
    guarded by its config.json: a DataFileWarning names it."""
    if not sweep_path.exists():
        return
    try:
        existing = read_json(sweep_path)
    except DataFileError as error:
        existing, problem = None, str(error)
    else:
        problem = None if isinstance(existing, dict) else f"{sweep_path}: expected a JSON object"
    if problem is not None:
        warnings.warn(f"{problem}: unusable, rewritten from the configurations' folders", DataFileWarning)
        return
    if {k: existing.get(k) for k in header} != header:
        raise DataFileError(f"{sweep_path}: this folder holds another sweep; use another --out or delete it")


def check_sweep_outputs(out_dir: str | os.PathLike, names) -> None:
    """Refuse a sweep folder holding files the sweep would replace that no sweep wrote: a sweep.csv
    without the sweep.json a sweep writes before it, or a configuration folder ``names`` (see
    :func:`configuration_name`) that is not an eval run's (:func:`~bopdist_eval.evaluate.harness.check_run_folder`).
    Whether an existing sweep.json is this sweep's is :func:`check_sweep_folder`'s to say."""
    from bopdist_eval.evaluate.harness import check_run_folder

    out_dir = Path(out_dir)
    if (out_dir / "sweep.csv").exists() and not (out_dir / "sweep.json").exists():
        raise DataFileError(f"{out_dir / 'sweep.csv'}: an existing file that bopdist sweep did not write ({out_dir} "
                            "holds no sweep.json): not replaced; use another --out")
    for name in names:
        if (out_dir / name).exists():
            check_run_folder(out_dir / name)


def _execute(tasks: list[SweepTask], executor: str, workers: int, ray_address: str | None, progress: bool):
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc="sweep", unit="config", disable=not progress)
    try:
        if executor == "serial" or workers <= 1 or len(tasks) <= 1:
            for task in tasks:
                yield task, run_task(task)
                bar.update(1)
        elif executor == "process":
            import multiprocessing

            # spawn: torch and GL state must not be inherited by forked workers.
            with multiprocessing.get_context("spawn").Pool(min(workers, len(tasks))) as pool:
                for task, row in zip(tasks, pool.imap(run_task, tasks)):
                    yield task, row
                    bar.update(1)
        elif executor == "ray":
            try:
                import ray
            except ImportError:
                raise DataFileError("--executor ray needs the ray package (pip install ray)") from None
            started = not ray.is_initialized()
            if started:
                ray.init(address=ray_address, num_cpus=None if ray_address else workers,
                         include_dashboard=False, log_to_driver=False)
            try:
                remote = ray.remote(num_cpus=1)(run_task)
                pending = {remote.remote(task): task for task in tasks}
                while pending:
                    done, _ = ray.wait(list(pending), num_returns=1)
                    task = pending.pop(done[0])
                    yield task, ray.get(done[0])
                    bar.update(1)
            finally:
                if started:
                    ray.shutdown()
        else:
            raise ValueError(f"unknown executor {executor!r} (choose {', '.join(EXECUTORS)})")
    finally:
        bar.close()


def run_sweep(method: str, base_params: dict, dataset, out_dir, grid: str = "paper", workers: int = 2,
              executor: str = "process", ray_address: str | None = None, harness=None,
              progress: bool = True, values: dict | None = None) -> list[dict]:
    """Run every configuration of ``grid`` (see the module docstring); returns the rows of sweep.csv.
    values: other values per parameter than the paper's (keys k, tau_corr, tau_dens, tau_score)."""
    from bopdist_eval.evaluate.harness import EvalParams

    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r} (choose {', '.join(EXECUTORS)})")
    harness = EvalParams() if harness is None else harness
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    overlap = sorted(set(base_params) & set(DEFAULTS))
    if overlap:
        raise DataFileError(f"--param {', '.join(overlap)}: swept by the grid; set the grid's values instead")
    values = PAPER_VALUES if values is None else values
    header = {"method": method, "grid": grid, "values": values, "base_params": base_params, "dataset": dataset.name,
              "split": dataset.split, "bop_path": str(dataset.root)}
    sweep_path = out_dir / "sweep.json"
    configs = grid_configurations(grid, values)
    check_sweep_outputs(out_dir, [configuration_name(config) for config in configs])
    check_sweep_folder(sweep_path, header)
    for name in ("sweep.json", "sweep.csv"):  # what a killed run left mid-write
        remove_stale_temporaries(out_dir / name)
    tasks = [SweepTask(method, {**base_params, **config}, str(dataset.root), dataset.name, dataset.split,
                       dataset.model_type, str(out_dir / configuration_name(config)),
                       json.loads(json.dumps(asdict(harness)))) for config in configs]
    rows: dict[str, dict] = {}

    def record(task: SweepTask, row: dict) -> None:
        config = {key: task.params[key] for key in DEFAULTS}
        rows[Path(task.out_dir).name] = {"name": Path(task.out_dir).name, **config, **row}
        ordered = [rows[Path(t.out_dir).name] for t in tasks if Path(t.out_dir).name in rows]
        atomic_write_json(sweep_path, {**header, "configurations": ordered})
        _write_csv(out_dir / "sweep.csv", ordered)

    # The defaults alone first: they fill the per-crop cache the others reuse.
    for task, row in _execute(tasks[:1], "serial", 1, None, progress):
        record(task, row)
    for task, row in _execute(tasks[1:], executor, workers, ray_address, progress):
        record(task, row)
    return [rows[Path(t.out_dir).name] for t in tasks]


def _write_csv(path: Path, rows: list[dict]) -> None:
    columns = ["name", *DEFAULTS, "P_MPD", "R_MPD", "P_MSD", "R_MSD", "AR_MSPD", "AR_MSSD", "rank_score",
               "hypotheses", "seconds_per_crop"]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())
