"""kill -9 at random moments of ``eval``, ``annotate``, ``synth`` and ``gt-info``: the rerun finishes with
the outputs of an uninterrupted run, file for file and byte for byte (issue: reliability).

Each command runs once uninterrupted (in-process, into ``ref/``), then in a subprocess into ``run/``
that is SIGKILLed at seeded random moments (once its first output file exists, after a random delay
drawn from the command's window), and then once more to completion (in-process). Every file under
``ref/`` and ``run/`` -- hidden ones included, so a temporary left by a kill counts -- must be the same.

What legitimately differs, and only for ``eval``: wall times, which a resumed run keeps for the
images it had done before the kill. Compared without them: the ``time`` column of predictions.csv
(the method's seconds for the image), ``time``/``crop_seconds`` and the stage seconds (keys kept) of
each cache entry, timing.json's seconds (``crops`` and the stage names kept), and the ``seconds``
(scoring time) of distrib.json and single.json. Everything else is compared byte for byte.

Before the rerun, a temporary as a kill mid-write leaves it is also planted in a folder the rerun
always cleans (kills at random moments may miss every write), so "every file the same" checks
that it is removed.

The fast set kills each command once (seed 0); ``-m slow`` kills each three times in one run, over
three seeds, and also ``synth --workers 2`` (spawned workers, which must die with their parent).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from tests.conftest import REPO, renderer_unavailable
from tests.robustness.cases_runs import eval_argv, make_runs_dataset
from tests.robustness.kit import DATASET, run_bopdist

# ----------------------------------------------------------------------------------------------
# What is compared


def _json_without(data: bytes, drop: Callable[[list[str], object], bool]) -> object:
    """The JSON content with every value for which ``drop(key path, value)`` holds set to None."""
    def walk(value, keys):
        if isinstance(value, dict):
            return {k: None if drop(keys + [k], v) else walk(v, keys + [k]) for k, v in value.items()}
        if isinstance(value, list):
            return [walk(v, keys) for v in value]
        return value
    return walk(json.loads(data), [])


def eval_comparable(name: str, data: bytes) -> object:
    """An eval output without its wall times (see the module docstring)."""
    if name == "predictions.csv":
        lines = data.decode().splitlines()
        column = lines[0].split(",").index("time")
        return [[field for index, field in enumerate(line.split(",")) if index != column] for line in lines]
    if name.startswith("cache/"):
        return _json_without(data, lambda keys, _: keys[-1] in ("time", "crop_seconds") or keys[:1] == ["stages"])
    if name == "timing.json":
        return _json_without(data, lambda keys, _: keys[-1] in ("seconds_total", "seconds_per_crop")
                             or (len(keys) == 2 and keys[0] in ("stages_total", "stages_per_crop")))
    if name in ("distrib.json", "single.json"):
        return _json_without(data, lambda keys, _: keys == ["seconds"])
    return data


def tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones too) by relative path."""
    return {str(path.relative_to(folder)): path.read_bytes() for path in sorted(folder.rglob("*")) if path.is_file()}


def assert_same_outputs(ref: Path, run: Path, comparable: Callable[[str, bytes], object] | None) -> None:
    expected, got = tree(ref), tree(run)
    assert sorted(got) == sorted(expected), (f"files only in the resumed run: {sorted(set(got) - set(expected))}; "
                                             f"missing there: {sorted(set(expected) - set(got))}")
    assert expected, "the uninterrupted run wrote nothing"
    for name in expected:
        if comparable is None:
            assert got[name] == expected[name], f"{name} differs"
        else:
            assert comparable(name, got[name]) == comparable(name, expected[name]), f"{name} differs"


# ----------------------------------------------------------------------------------------------
# The commands


@dataclass(frozen=True)
class Command:
    """A command under test. build(work): its inputs under ``work``; argv(out): its arguments writing to
    ``work/out`` (relative paths, run in ``work``); first: glob (under ``out``) of a file that shows
    the run is writing; window: kill delays are drawn from [0, window] seconds after it appears;
    comparable(name, bytes): what is compared of an output (None: its bytes); gl: needs a renderer;
    stale: temporaries (under ``out``) as a kill mid-write leaves them, planted before the rerun in
    folders the rerun always cleans, so that every run checks the cleaning (kills may miss a write)."""

    name: str
    build: Callable[[Path], None]
    argv: Callable[[str], list[str]]
    first: str
    window: float
    comparable: Callable[[str, bytes], object] | None = None
    gl: bool = True
    stale: tuple[str, ...] = ()


def _build_dataset(scenes: int, images: int) -> Callable[[Path], None]:
    return lambda work: make_runs_dataset(work / "bop", scenes=scenes, images=images) and None


def _dataset_argv(command: str, *options: str) -> Callable[[str], list[str]]:
    return lambda out: [command, "--dataset", DATASET, "--bop-path", "bop", "--out", out, "--quiet", *options]


COMMANDS = {
    # 40 images of gt-single: ~0.3 s of cache entries (an fsync each), then the scores.
    "eval": Command("eval", _build_dataset(4, 10), eval_argv, "cache/*.json", 0.4, eval_comparable, gl=False,
                    stale=("cache/.000001_000000.json.zz9zz9zz.tmp.json", ".predictions.csv.zz9zz9zz.tmp.csv")),
    # 4 scenes of 3 images, masks written per image, scene_gt_info.json last.
    "gt-info": Command("gt-info", _build_dataset(4, 3), _dataset_argv("gt-info"), "*/mask/*.png", 0.3),
    # The global symmetries as candidates (no `bopdist symmetries` step); a scene file per scene, then stats.
    "annotate": Command("annotate", _build_dataset(4, 2), _dataset_argv("annotate", "--candidates", "models_info"),
                        "*/scene_gt_distrib.json", 0.6, stale=(".gt_distrib_stats.json.zz9zz9zz.tmp.json",)),
    # The kit's two boxes as models, the tiny preset's test split only (2 scenes of 3 images), one process.
    "synth": Command("synth", _build_dataset(1, 2),
                     lambda out: ["synth", "--preset", "tiny", "--models", "bop/lmo/models_eval", "--splits", "test",
                                  "--workers", "1", "--out", out, "--quiet"],
                     "synth/test/000001/rgb/*.png", 2.0,
                     stale=("synth/.test_targets_bop19.json.zz9zz9zz.tmp.json",)),
    # Two spawned workers: a kill leaves them running until their scene is written; the rerun starts at once.
    "synth-workers": Command("synth", _build_dataset(1, 2),
                             lambda out: ["synth", "--preset", "tiny", "--models", "bop/lmo/models_eval", "--splits",
                                          "test", "--workers", "2", "--out", out, "--quiet"],
                             "synth/test/*/rgb/*.png", 2.0),
}
FAST = ["eval", "gt-info", "annotate", "synth"]


def _wait_for(pattern: str, folder: Path, process: subprocess.Popen, timeout: float = 60.0) -> bool:
    """Polls until a file matching ``pattern`` exists under ``folder`` (True) or the process ended (False)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if folder.is_dir() and next(folder.glob(pattern), None) is not None:
            return True
        if process.poll() is not None:
            return False
        time.sleep(0.002)
    raise AssertionError(f"no {pattern} under {folder} after {timeout} s")


def kill_runs(command: Command, work: Path, seed: int, kills: int) -> list[float]:
    """Runs ``command`` into ``work/run`` in subprocesses, each SIGKILLed at a random moment, until
    ``kills`` kills landed on a running process (a run that finished first is not counted, and the
    next delay is drawn from a window half as long). Returns the delays (seconds after the first
    output appeared) of the kills that landed."""
    rng = np.random.default_rng([seed, sum(map(ord, command.name))])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    window, landed = command.window, []
    for _ in range(4 * kills):
        if len(landed) == kills:
            break
        delay = float(rng.uniform(0.0, window))
        process = subprocess.Popen([sys.executable, "-m", "bopdist_eval.cli", *command.argv("run")], cwd=work,
                                   env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            if _wait_for(command.first, work / "run", process):
                time.sleep(delay)
            if process.poll() is None:
                process.send_signal(signal.SIGKILL)
                landed.append(delay)
            else:
                window /= 2
            process.wait(timeout=60)
            stderr = process.stderr.read().decode(errors="replace")
            assert process.returncode in (0, -signal.SIGKILL), f"exit {process.returncode}:\n{stderr[-3000:]}"
            assert "Traceback" not in stderr, stderr[-3000:]
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()
            process.stderr.close()
    assert len(landed) == kills, f"only {len(landed)} of {kills} kills landed on a running {command.name}"
    return landed


def check_kill_resume(name: str, work: Path, seed: int, kills: int) -> None:
    command = COMMANDS[name]
    if command.gl and renderer_unavailable() is not None:
        pytest.skip(str(renderer_unavailable()))
    command.build(work)
    code, _, stderr, escaped, _ = run_bopdist(command.argv("ref"), work)
    assert code == 0 and escaped is None, stderr
    kill_runs(command, work, seed, kills)
    for name in command.stale:
        (work / "run" / name).write_text("{")
    code, stdout, stderr, escaped, _ = run_bopdist(command.argv("run"), work)
    assert code == 0 and escaped is None, stderr
    assert "warning" not in stderr, stderr  # a killed run leaves nothing that needs a warning
    assert_same_outputs(work / "ref", work / "run", command.comparable)


@pytest.mark.parametrize("name", FAST)
def test_one_kill_then_resume_gives_the_uninterrupted_outputs(name, tmp_path):
    check_kill_resume(name, tmp_path, seed=0, kills=1)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("name", list(COMMANDS))
def test_three_kills_then_resume_gives_the_uninterrupted_outputs(name, seed, tmp_path):
    check_kill_resume(name, tmp_path, seed=seed, kills=3)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_workers_die_with_a_killed_parent(tmp_path):
    """synth and annotate start their spawned workers with die_with_parent: a kill -9 of the run leaves
    none of them behind to write beside the rerun (without it, a busy worker finishes its task first:
    here a 30 s sleep)."""
    script = ("import multiprocessing, os, sys, time\n"
              "from bopdist_eval.io import die_with_parent\n"
              "if __name__ == '__main__':\n"
              "    pool = multiprocessing.get_context('spawn').Pool(1, initializer=die_with_parent,"
              " initargs=(os.getpid(),))\n"
              "    pool.apply(time.sleep, (0,))\n"
              "    pool.apply_async(time.sleep, (30,))  # busy, as a worker rendering a scene\n"
              "    print(*[worker.pid for worker in pool._pool], flush=True)\n"
              "    time.sleep(60)\n")
    (tmp_path / "run.py").write_text(script)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, str(tmp_path / "run.py")], stdout=subprocess.PIPE, env=env)
    worker = None
    try:
        worker = int(parent.stdout.readline())
        assert _alive(worker)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 5
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not _alive(worker), "the worker outlived its killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        parent.stdout.close()
        if worker is not None and _alive(worker):
            os.kill(worker, signal.SIGKILL)
