"""Parameter sweeps of a method: ``bopdist sweep --method NAME [--grid paper|full|KEY=V1,V2,...]``.

Every configuration is a full ``bopdist eval`` run (harness.run_evaluation) in its own folder
``OUT/<name>/`` (predictions, metrics, timing, cache: each configuration is kept and resumes on
its own), and ``OUT/sweep.json`` / ``OUT/sweep.csv`` collect one row per configuration (its name,
the swept parameters, the metrics).

Grids (:func:`parse_grid`) come from the method: its class declares ``sweep_grid`` (parameter ->
values; :func:`bopdist_eval.api.sweep_grid`) and its parameters' defaults
(:func:`bopdist_eval.api.method_parameters`; for Corr2Distrib those of ``InferenceParams``).
``paper`` varies one parameter at a time around the defaults (Corr2Distrib, the paper's Table III:
k ∈ {3, 4, 5, 6} and the default 2, τ_corr ∈ {0.60, ..., 0.80}, τ_dens ∈ {5, 10, 15, 20}, τ_score ∈
{0.80, ..., 0.95}: 15 configurations), ``full`` is the product of the declared values (400), and ``KEY=V1,V2,...``
(repeatable: the product over the keys) gives the values explicitly, e.g. ``bop-csv``'s
``top=1,5,10,all`` (each value read as JSON, else kept as text). A configuration's folder is named
after its values (``k=2_tau_corr=0.65_tau_dens=10_tau_score=0.9``, ``top=all``).

The first configuration (the defaults, or the first explicit values) runs alone first, so the
method's per-crop cache (for Corr2Distrib: stage 1, the network, and stage 2, the correspondences at
the default τ_corr) is filled once; the others then run in parallel and only redo the stages that
depend on the parameters. Executors: ``process`` (a pool of spawned processes on this machine),
``serial``, or ``ray`` (Ray's task API: ``ray.init(address)`` joins a cluster, no address starts a
local one; the folders must be on storage the workers share).
"""

from __future__ import annotations

import csv
import inspect
import io
import itertools
import json
import os
import re
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import bopdist_eval.api as api
from bopdist_eval.io import (DataFileError, DataFileWarning, atomic_write_json, atomic_write_text, read_json,
                             remove_stale_temporaries)

EXECUTORS = ("process", "serial", "ray")
NAMED_GRIDS = ("paper", "full")
#: sweep.json keys added since the first sweeps: an older sweep.json without them still resumes.
ADDED_HEADER_KEYS = ("defaults", "parameters")
METRIC_COLUMNS = ("P_MPD", "R_MPD", "P_MSD", "R_MSD", "AR_MSPD", "AR_MSSD", "rank_score", "hypotheses",
                  "seconds_per_crop")


@dataclass(frozen=True)
class SweepGrid:
    """The configurations a sweep runs. spec: the grid's name ("paper", "full") or the ``--grid
    KEY=V1,V2,...`` specs; values: swept parameter -> its values (in order); defaults: swept
    parameter -> the method's default (None: it has none); configurations: parameter -> value, one
    dict per run, the first the one that runs alone first."""

    method: str
    spec: str | tuple[str, ...]
    values: dict
    defaults: dict
    configurations: tuple[dict, ...]

    @property
    def parameters(self) -> list[str]:
        return list(self.values)

    @property
    def label(self) -> str:
        """The grid in a folder name: ``paper``, ``full``, ``top=1,5,10,all``."""
        return self.spec if isinstance(self.spec, str) else "_".join(self.spec)

    def names(self) -> list[str]:
        """The configurations' folder names (:func:`configuration_name`), in order."""
        return [configuration_name(config) for config in self.configurations]


def grid_configurations(grid: str, values: dict, defaults: dict) -> list[dict]:
    """The configurations of a named grid ("paper": one parameter at a time around the defaults;
    "full": the product of the values), the defaults first, without duplicates."""
    if grid == "paper":
        configs = [dict(defaults)]
        for name, options in values.items():
            configs += [{**defaults, name: value} for value in options if value != defaults[name]]
    elif grid == "full":
        names = list(values)
        configs = [dict(zip(names, combo)) for combo in itertools.product(*(values[n] for n in names))]
        configs.sort(key=lambda c: c != defaults)  # the defaults first
    else:
        raise ValueError(f"unknown grid {grid!r} (choose {', '.join(NAMED_GRIDS)})")
    return configs


def configuration_name(config: dict) -> str:
    """A folder name: ``k=2_tau_corr=0.65_tau_dens=10_tau_score=0.9``, ``top=all``, ``strict=true``
    (booleans and None spelt as on the command line, in JSON)."""
    def text(value) -> str:
        if isinstance(value, bool) or value is None:
            return json.dumps(value)
        return f"{value:g}" if isinstance(value, float) else str(value)

    return "_".join(f"{key}={text(value)}" for key, value in config.items())


def _method_parameters(method: str) -> tuple[dict, bool]:
    cls = api.method_class(method)
    return api.method_parameters(cls), api.accepts_any_parameter(cls)


def _parameter_list(known: dict) -> str:
    return ", ".join(known) or "none"


def named_grid(method: str, name: str = "paper", values: dict | None = None) -> SweepGrid:
    """The grid ``name`` ("paper" or "full") over ``values`` (parameter -> values; None: the
    method's declared ``sweep_grid``), around the method's defaults."""
    if name not in NAMED_GRIDS:
        raise DataFileError(f"--grid {name}: unknown grid (choose {', '.join(NAMED_GRIDS)}, or give KEY=V1,V2,...)")
    known, _ = _method_parameters(method)
    if values is None:
        values = api.sweep_grid(api.method_class(method))
        if not values:
            raise DataFileError(f"{method} declares no sweep grid; give --grid KEY=V1,V2,...")
    values = {key: list(options) for key, options in values.items()}
    unknown = [key for key in values if key not in known]
    if unknown:
        raise DataFileError(f"--grid {name}: {method} has no parameter {', '.join(unknown)} (its parameters: "
                            f"{_parameter_list(known)})")
    required = [key for key in values if known[key] is inspect.Parameter.empty]
    if required:
        raise DataFileError(f"--grid {name}: {method}'s {', '.join(required)} has no default to vary around; "
                            "give --grid KEY=V1,V2,...")
    defaults = {key: known[key] for key in values}
    return _checked(SweepGrid(method, name, values, defaults,
                              tuple(grid_configurations(name, values, defaults))))


def parse_value(text: str):
    """One ``--grid`` value: JSON when it parses (1 -> int, 0.65 -> float), else the text (all -> "all")."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_grid(method: str, specs: list[str] | tuple[str, ...] | str | None = None) -> SweepGrid:
    """``--grid`` values -> the sweep's grid: none or ["paper"] (the default), ["full"], or
    ``KEY=V1,V2,...`` specs (several keys: their product, in the order given). DataFileError (one
    line): a spec that is not KEY=V1,V2,..., a parameter the method does not take (naming those it
    does), a key given twice, a named grid mixed with explicit values, a method without a grid."""
    specs = [specs] if isinstance(specs, str) else list(specs or ["paper"])
    named = [spec for spec in specs if spec in NAMED_GRIDS]
    if named:
        if len(specs) > 1:
            raise DataFileError(f"--grid {' '.join(specs)}: give one named grid ({', '.join(NAMED_GRIDS)}) or "
                                "KEY=V1,V2,... values, not both")
        return named_grid(method, named[0])
    known, any_parameter = _method_parameters(method)
    values: dict[str, list] = {}
    for spec in specs:
        key, sep, text = spec.partition("=")
        key = key.strip()
        options = [part.strip() for part in text.split(",")] if sep else []
        if not key or not options or any(not part for part in options):
            raise DataFileError(f"--grid {spec}: expected {' or '.join(NAMED_GRIDS)} or KEY=V1,V2,...")
        if key not in known and not any_parameter:
            raise DataFileError(f"--grid {spec}: {method} has no parameter {key} (its parameters: "
                                f"{_parameter_list(known)})")
        if key in values:
            raise DataFileError(f"--grid {spec}: {key} is given twice")
        values[key] = [parse_value(part) for part in options]
    defaults = {key: None if known.get(key, inspect.Parameter.empty) is inspect.Parameter.empty else known[key]
                for key in values}
    configurations = tuple(dict(zip(values, combo)) for combo in itertools.product(*values.values()))
    return _checked(SweepGrid(method, tuple(specs), values, defaults, configurations))


_FOLDER_NAME = re.compile(r"^[\w.=+,-]+$")


def _checked(grid: SweepGrid) -> SweepGrid:
    """Every configuration has its own folder name (of plain characters) and appears once."""
    names = grid.names()
    for name, config in zip(names, grid.configurations):
        if not _FOLDER_NAME.match(name) or name.startswith("."):
            raise DataFileError(f"--grid {grid.label}: configuration {name!r} cannot be a folder name "
                                "(use values of letters, digits and . + -)")
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise DataFileError(f"--grid {grid.label}: configuration {repeated[0]} appears more than once")
    return grid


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
    from bopdist_eval.evaluate.harness import EvalParams, run_evaluation

    dataset = BopDataset(task.bop_path, task.dataset, task.split, model_type=task.model_type)
    from bopdist_eval.evaluate.crops import CropParams

    harness = dict(task.harness)
    harness["distribution"] = DistributionParams(**harness["distribution"])
    if "crops" in harness:
        harness["crops"] = CropParams(**harness["crops"])
    method = api.build_method(task.method, dict(task.params))
    summary = run_evaluation(method, dataset, task.out_dir, EvalParams(**harness), progress=False)
    timing = read_json(Path(task.out_dir) / "timing.json")
    return {"P_MPD": summary.distrib["mpd"]["P"], "R_MPD": summary.distrib["mpd"]["R"],
            "P_MSD": summary.distrib["msd"]["P"], "R_MSD": summary.distrib["msd"]["R"],
            "AR_MSPD": summary.single["mspd"]["AR"], "AR_MSSD": summary.single["mssd"]["AR"],
            "rank_score": summary.distrib.get("rank_score"), "hypotheses": summary.hypotheses,
            "seconds_per_crop": timing["seconds_per_crop"], "stages_per_crop": timing["stages_per_crop"],
            "gt": summary.gt}


def check_sweep_folder(sweep_path: Path, header: dict) -> None:
    """Refuse a folder whose sweep.json names another sweep (DataFileError); a sweep.json from before
    the keys of :data:`ADDED_HEADER_KEYS` is compared without them. An unreadable sweep.json (cut
    short, garbled, not an object) is rewritten from the configurations' own folders, each guarded by
    its config.json: a DataFileWarning names it."""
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
    keys = [key for key in header if key in existing or key not in ADDED_HEADER_KEYS]
    if {key: existing.get(key) for key in keys} != {key: header[key] for key in keys}:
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


def run_sweep(method: str, base_params: dict, dataset, out_dir, grid: SweepGrid | None = None, workers: int = 2,
              executor: str = "process", ray_address: str | None = None, harness=None,
              progress: bool = True) -> list[dict]:
    """Run every configuration of ``grid`` (:func:`parse_grid`; None: the method's "paper" grid) with
    the method's other parameters ``base_params``; returns the rows of sweep.csv (name, the swept
    parameters, the metrics)."""
    from bopdist_eval.evaluate.harness import EvalParams

    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r} (choose {', '.join(EXECUTORS)})")
    grid = parse_grid(method) if grid is None else grid
    if grid.method != method:
        raise ValueError(f"a grid of {grid.method} given to a sweep of {method}")
    harness = EvalParams() if harness is None else harness
    overlap = sorted(set(base_params) & set(grid.parameters))
    if overlap:
        raise DataFileError(f"--param {', '.join(overlap)}: swept by the grid; set the grid's values instead")
    known, any_parameter = _method_parameters(method)
    unknown = sorted(set(base_params) - set(known))
    if unknown and not any_parameter:  # refused here, not in a worker after the first configuration
        raise api.MethodError(f"{method}: unknown parameter(s) {', '.join(unknown)} (its parameters: "
                              f"{_parameter_list(known)}; see `bopdist methods {method}`)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    header = {"method": method, "grid": grid.spec if isinstance(grid.spec, str) else list(grid.spec),
              "values": grid.values, "defaults": grid.defaults, "parameters": grid.parameters,
              "base_params": base_params, "dataset": dataset.name, "split": dataset.split,
              "bop_path": str(dataset.root)}
    header = json.loads(json.dumps(header))  # as sweep.json holds it (tuples as lists)
    sweep_path = out_dir / "sweep.json"
    check_sweep_outputs(out_dir, grid.names())
    check_sweep_folder(sweep_path, header)
    for name in ("sweep.json", "sweep.csv"):  # what a killed run left mid-write
        remove_stale_temporaries(out_dir / name)
    tasks = [SweepTask(method, {**base_params, **config}, str(dataset.root), dataset.name, dataset.split,
                       dataset.model_type, str(out_dir / name), json.loads(json.dumps(asdict(harness))))
             for name, config in zip(grid.names(), grid.configurations)]
    rows: dict[str, dict] = {}

    def record(task: SweepTask, row: dict) -> None:
        config = {key: task.params[key] for key in grid.parameters}
        rows[Path(task.out_dir).name] = {"name": Path(task.out_dir).name, **config, **row}
        ordered = [rows[Path(t.out_dir).name] for t in tasks if Path(t.out_dir).name in rows]
        atomic_write_json(sweep_path, {**header, "configurations": ordered})
        _write_csv(out_dir / "sweep.csv", ordered, grid.parameters)

    # The first configuration alone first: it fills the per-crop cache the others reuse.
    for task, row in _execute(tasks[:1], "serial", 1, None, progress):
        record(task, row)
    for task, row in _execute(tasks[1:], executor, workers, ray_address, progress):
        record(task, row)
    return [rows[Path(t.out_dir).name] for t in tasks]


def _write_csv(path: Path, rows: list[dict], parameters: list[str]) -> None:
    columns = ["name", *parameters, *METRIC_COLUMNS]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())
