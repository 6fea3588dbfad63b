"""kill -9 of a folder ``bopdist score DIR --out OUT`` at seeded random moments of its writing: the
folder never shows new per-file scores beside a stale leaderboard (a killed run leaves either the
earlier run's outputs untouched, or no leaderboard and a manifest saying ``"complete": false``, or
all the new outputs), and the rerun leaves OUT byte-identical to an uninterrupted run, hidden files
included (only the measured ``"seconds"`` of the score JSONs are set aside) (issue: reliability,
"data loss").

The command runs in a real subprocess, killed with SIGKILL. Writing a handful of small files takes
milliseconds, so a wrapper stalls the k-th atomic write (k drawn from a seeded generator) between
its temporary file and the rename, and says so on stdout: the kill lands exactly there, leaving the
temporary behind as a real kill would. The wrapper imports once and forks one process per run.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

from tests.robustness.kit import make_dataset, submission_rows, write_submission

WRAPPER = '''
import contextlib, os, sys, time
import bopdist_eval.io as bio
from bopdist_eval.cli import main

original = bio.atomic_path
progress = {"stall": 0, "count": 0}


@contextlib.contextmanager
def stalling_atomic_path(path):
    with original(path) as tmp:
        yield tmp
        progress["count"] += 1
        if progress["count"] == progress["stall"]:  # written, not yet renamed: the test kills us here
            print(f"stalled {os.getpid()} {path}", flush=True)
            time.sleep(60)


bio.atomic_path = stalling_atomic_path
for line in sys.stdin:  # one run per line: the write to stall in; each run a forked process (imports paid once)
    sys.stdout.flush()
    pid = os.fork()
    if pid == 0:
        progress["stall"] = int(line)
        code = main(sys.argv[1:])
        sys.stdout.flush()
        os._exit(code)
    print(f"done {os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])}", flush=True)
'''
METHODS = 4
#: the per-file JSON and CSV of each method, the page (report.html), the leaderboard, the manifest twice
#: (incomplete, complete)
WRITES = 2 * METHODS + 4


def _write_submissions(folder: Path, version: int) -> None:
    """METHODS submissions: the GT with instance i shifted by (i % (m + 2)) * 10 mm * version in x."""
    for method in range(METHODS):
        def shift(index: int, row: dict, method=method) -> dict:
            t = np.array(row["t"].split(), dtype=float)
            t[0] += 10.0 * version * (index % (method + 2))
            return {**row, "t": " ".join(repr(float(v)) for v in t)}
        write_submission(folder / f"m{method}_lmo-test.csv", submission_rows(shift))


def _score_in_process(tmp: Path, out: str) -> None:
    from bopdist_eval.cli import main

    previous = os.getcwd()
    os.chdir(tmp)
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            assert main(["score", "subs", "--bop-path", "bop", "--out", out, "--quiet"]) == 0
    finally:
        os.chdir(previous)


def _snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones too), the measured ``"seconds"`` of score JSONs set to 0."""
    files = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            data = path.read_bytes()
            if path.suffix == ".json":
                data = re.sub(rb'"seconds": [0-9.e+-]+', b'"seconds": 0', data)
            files[str(path.relative_to(folder))] = data
    return files


def _visible(state: dict[str, bytes]) -> dict[str, bytes]:
    return {name: data for name, data in state.items() if not name.startswith(".")}


def _kill_each(tmp: Path, wrapper: Path, writes: list[int], after_kill) -> None:
    """For each k of ``writes``: run score (a forked process of one wrapper process), SIGKILL it in its
    k-th atomic write (between the temporary file and its rename), then call ``after_kill(k)``."""
    command = [sys.executable, str(wrapper), "score", "subs", "--bop-path", "bop", "--out", "out", "--quiet"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    process = subprocess.Popen(command, cwd=tmp, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        for write in writes:
            process.stdin.write(f"{write}\n")
            process.stdin.flush()
            for line in process.stdout:
                if line.startswith("stalled "):
                    os.kill(int(line.split()[1]), signal.SIGKILL)
                elif line.startswith("done "):
                    assert int(line.split()[1]) == -signal.SIGKILL, (write, line)
                    break
            else:
                raise AssertionError(f"the wrapper ended before write {write} was killed")
            after_kill(write)
    finally:
        process.stdin.close()
        process.stdout.close()
        process.wait(timeout=120)


def test_killed_folder_score_is_marked_and_the_rerun_is_identical(tmp_path):
    make_dataset(tmp_path / "bop")
    _write_submissions(tmp_path / "subs", version=2)
    _score_in_process(tmp_path, "reference")
    reference = _snapshot(tmp_path / "reference")
    assert json.loads(reference[".bopdist-outputs.json"])["complete"] is True

    # An earlier complete run on other submissions: its leaderboard is what must not stay beside new scores.
    _write_submissions(tmp_path / "subs", version=1)
    _score_in_process(tmp_path, "out")
    stale = _snapshot(tmp_path / "out")
    assert stale["leaderboard.csv"] != reference["leaderboard.csv"]
    _write_submissions(tmp_path / "subs", version=2)

    wrapper = tmp_path / "stalling_bopdist.py"
    wrapper.write_text(WRAPPER)
    # One kill in each phase: the first manifest (incomplete), a per-file score, the page, the leaderboard or
    # the last manifest (complete); the write within the phase drawn from a seeded generator.
    rng = np.random.default_rng(13)
    writes = [1, int(rng.integers(2, 2 * METHODS + 2)), int(rng.integers(2 * METHODS + 2, WRITES + 1))]

    def check(write: int) -> None:
        state = _snapshot(tmp_path / "out")
        assert any(name.startswith(".") and ".tmp." in name for name in state), write  # killed mid-write
        if "leaderboard.csv" in state:  # killed before the first per-file score or after the leaderboard
            assert _visible(state) in (_visible(stale), _visible(reference)), write
        else:  # a partial run says so
            assert json.loads(state[".bopdist-outputs.json"])["complete"] is False, write

    _kill_each(tmp_path, wrapper, writes, check)
    _score_in_process(tmp_path, "out")
    assert _snapshot(tmp_path / "out") == reference
