"""The robustness suite's kit: a small valid BOP dataset, cases, and how one case is run and judged.

A :class:`Case` builds its own inputs under a fresh folder (a copy of the small dataset with one
thing broken), names the ``bopdist`` command line to run there, and says what must come out:

- ``"error"``: exit code 2 and one line ``bopdist: error: FILE[:LINE]: problem`` on stderr;
- ``"warning"``: exit code 0 and at least one ``bopdist: warning: ...`` line;
- ``"ok"``: exit code 0 (a correct score: ``check`` asserts the numbers).

Whatever the expectation, no file that existed before the command may change (hashed before and
after), and no exception may escape ``bopdist_eval.cli.main`` (that is a traceback for a user).

This module imports nothing from ``bopdist_eval`` at import time, so that ``outcomes.py`` can run
the same cases against another checkout of the code (the "before" column of the outcome table).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

# ----------------------------------------------------------------------------------------------
# A small valid dataset (BOP layout), written with plain json / text so that no toolkit code is needed.

DATASET = "lmo"          # a built-in dataset name: 640 px wide images, split folder "test"
SPLIT_DIR = "test"
K = [600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0]


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def box_mesh(size) -> tuple[np.ndarray, np.ndarray]:
    """A closed box centred at the origin: 8 vertices, 12 outward triangles."""
    hx, hy, hz = (s / 2 for s in size)
    vertices = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return vertices, faces


def ply_text(vertices: np.ndarray, faces: np.ndarray) -> str:
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}",
             "property float x", "property float y", "property float z",
             f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(repr(float(c)) for c in v) for v in vertices]
    lines += ["3 " + " ".join(str(int(i)) for i in f) for f in faces]
    return "\n".join(lines) + "\n"


#: Object 1: a square plate with a 4-fold symmetry about z; object 2: an asymmetric brick.
OBJECTS = {1: (80.0, 80.0, 20.0), 2: (60.0, 30.0, 10.0)}


def gt_poses() -> dict[str, list[dict]]:
    """scene_gt.json content: image 0 holds objects 1, 1, 2; image 1 holds objects 2, 1."""
    def pose(obj_id, R, t):
        return {"obj_id": obj_id, "cam_R_m2c": np.asarray(R).ravel().tolist(), "cam_t_m2c": list(map(float, t))}
    return {
        "0": [pose(1, rot_z(0.3) @ rot_x(0.4), [-100.0, 0.0, 800.0]),
              pose(1, rot_z(-0.2) @ rot_x(-0.3), [100.0, 20.0, 750.0]),
              pose(2, rot_x(0.5), [0.0, -120.0, 700.0])],
        "1": [pose(2, rot_z(1.0) @ rot_x(0.2), [30.0, 40.0, 650.0]),
              pose(1, rot_x(0.6), [-60.0, -50.0, 900.0])],
    }


def models_info() -> dict[str, dict]:
    four_fold = [np.vstack([np.hstack([rot_z(k * np.pi / 2), np.zeros((3, 1))]), [0, 0, 0, 1]]).ravel().tolist()
                 for k in (1, 2, 3)]
    info = {str(obj): {"diameter": float(np.linalg.norm(size)),
                       "min_x": -size[0] / 2, "min_y": -size[1] / 2, "min_z": -size[2] / 2,
                       "size_x": size[0], "size_y": size[1], "size_z": size[2]}
            for obj, size in OBJECTS.items()}
    info["1"]["symmetries_discrete"] = four_fold
    return info


def write_json(path: Path, content) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(content))
    return path


def make_dataset(root: Path) -> Path:
    """Write the small dataset to ``root/lmo``; returns the dataset folder.

    Models in ``models_eval`` (and ``models_info.json``), one scene (000001) with two images,
    cameras, GT, ``scene_gt_info.json`` (visib_fract only) and ``test_targets_bop19.json``.
    """
    dataset = Path(root) / DATASET
    models = dataset / "models_eval"
    models.mkdir(parents=True, exist_ok=True)
    for obj, size in OBJECTS.items():
        (models / f"obj_{obj:06d}.ply").write_text(ply_text(*box_mesh(size)))
    write_json(models / "models_info.json", models_info())
    scene = dataset / SPLIT_DIR / "000001"
    gts = gt_poses()
    write_json(scene / "scene_gt.json", gts)
    write_json(scene / "scene_gt_info.json",
               {im: [{"visib_fract": 0.9 - 0.1 * index} for index in range(len(entries))]
                for im, entries in gts.items()})
    write_json(scene / "scene_camera.json", {im: {"cam_K": K, "depth_scale": 1.0} for im in gts})
    targets = [{"scene_id": 1, "im_id": 0, "obj_id": 1, "inst_count": 2},
               {"scene_id": 1, "im_id": 0, "obj_id": 2, "inst_count": 1},
               {"scene_id": 1, "im_id": 1, "obj_id": 2, "inst_count": 1},
               {"scene_id": 1, "im_id": 1, "obj_id": 1, "inst_count": 1}]
    write_json(dataset / "test_targets_bop19.json", targets)
    return dataset


def submission_rows(perturb: Callable[[int, dict], dict | None] | None = None) -> list[str]:
    """The GT written as a BOP19 submission (one row per GT instance, score 1, time 0.5),
    with inst_id; ``perturb(index, row)`` may change a row (dict of field texts) or drop it (None)."""
    rows = []
    index = 0
    for im, entries in gt_poses().items():
        for gt_id, entry in enumerate(entries):
            row = {"scene_id": "1", "im_id": im, "obj_id": str(entry["obj_id"]), "score": "1.0",
                   "R": " ".join(repr(v) for v in entry["cam_R_m2c"]),
                   "t": " ".join(repr(v) for v in entry["cam_t_m2c"]), "time": "0.5", "inst_id": str(gt_id)}
            if perturb is not None:
                row = perturb(index, row)
            index += 1
            if row is not None:
                rows.append(row)
    return rows


def csv_text(rows: list[dict], columns=("scene_id", "im_id", "obj_id", "score", "R", "t", "time"),
             header: bool = True) -> str:
    lines = [",".join(columns)] if header else []
    lines += [",".join(row[c] for c in columns) for row in rows]
    return "\n".join(lines) + "\n"


def write_submission(path: Path, rows: list[dict] | None = None, distribution: bool = False, **options) -> Path:
    columns = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time") + (("inst_id",) if distribution else ())
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(csv_text(submission_rows() if rows is None else rows, columns, **options))
    return path


# ----------------------------------------------------------------------------------------------
# Cases and outcomes


@dataclass(frozen=True)
class Case:
    """One robustness case.

    id: short unique name (``area/what``); area: a heading of the issue ("data loss", ...);
    build(tmp) -> argv: writes the inputs under ``tmp`` and returns the ``bopdist`` arguments
    (run with ``tmp`` as the working directory); expect: "error" | "warning" | "ok";
    pattern: a regex the error line (or one of the warning lines) must match;
    check(tmp, outcome): optional further assertions (numbers in an output file, ...);
    rewrites: files (relative to ``tmp``) that are the command's own state, which it is meant to
    replace (e.g. a corrupt cache entry it recomputes): exempt from the no-input-changed rule.
    """

    id: str
    area: str
    description: str
    build: Callable[[Path], list[str]]
    expect: str
    pattern: str | None = None
    check: Callable[[Path, "Outcome"], None] | None = None
    rewrites: tuple[str, ...] = ()


@dataclass
class Outcome:
    kind: str            # "error" | "warning" | "ok" | "traceback" | "exit N"
    exit_code: int | None
    stdout: str
    stderr: str
    message: str = ""    # the error line, the first warning line, or the exception's last line
    changed: list[str] = field(default_factory=list)    # input files changed or removed
    runtime_warnings: list[str] = field(default_factory=list)  # Python warnings that reached the user

    @property
    def warnings(self) -> list[str]:
        return [line for line in self.stderr.splitlines() if line.startswith("bopdist: warning:")]

    def summary(self) -> str:
        text = self.kind
        if self.message:
            text += f": {self.message}"
        if self.changed:
            text += f" [CHANGED: {', '.join(self.changed)}]"
        return text


def file_hashes(root: Path) -> dict[str, str]:
    hashes = {}
    for path in sorted(Path(root).rglob("*")):
        if path.is_file() and not path.is_symlink():
            hashes[str(path.relative_to(root))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return hashes


def run_bopdist(argv: list[str], cwd: Path) -> tuple[int | None, str, str, BaseException | None, list[str]]:
    """``bopdist_eval.cli.main(argv)`` in-process, in ``cwd``: (exit code, stdout, stderr, escaped exception,
    Python warnings raised and not turned into the tool's own lines)."""
    from bopdist_eval.cli import main

    out, err = io.StringIO(), io.StringIO()
    previous = os.getcwd()
    escaped = None
    code = None
    os.chdir(cwd)
    try:
        with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(out), \
                contextlib.redirect_stderr(err):
            warnings.simplefilter("always")
            try:
                code = main(argv)
            except SystemExit as exit_:  # argparse: usage errors exit 2 with a usage line
                code = exit_.code if isinstance(exit_.code, int) else 1
            except BaseException as error:  # noqa: BLE001 - what escapes main is what a user sees
                escaped = error
                err.write("".join(traceback.format_exception(error)))
    finally:
        os.chdir(previous)
    python_warnings = [f"{w.category.__name__}: {w.message}" for w in caught
                       if not issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning))]
    return code, out.getvalue(), err.getvalue(), escaped, python_warnings


def judge(code, stdout: str, stderr: str, escaped) -> tuple[str, str]:
    """(kind, message) of a finished command."""
    lines = stderr.splitlines()
    if escaped is not None:
        return "traceback", f"{type(escaped).__name__}: {escaped}".splitlines()[0][:200]
    errors = [line for line in lines if line.startswith("bopdist: error:")]
    if code == 2 and errors:
        return "error", errors[-1]
    if code == 0:
        found = [line for line in lines if line.startswith("bopdist: warning:")]
        return ("warning", found[0]) if found else ("ok", "")
    return f"exit {code}", (lines[-1] if lines else "")


def run_case(case: Case, tmp: Path) -> Outcome:
    tmp = Path(tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    argv = case.build(tmp)
    before = file_hashes(tmp)
    code, stdout, stderr, escaped, python_warnings = run_bopdist(argv, tmp)
    after = file_hashes(tmp)
    changed = [name for name, digest in before.items() if after.get(name) != digest and name not in case.rewrites]
    kind, message = judge(code, stdout, stderr, escaped)
    return Outcome(kind, code, stdout, stderr, message, changed, python_warnings)


def assert_outcome(case: Case, outcome: Outcome, tmp: Path) -> None:
    """What every case must satisfy (the test of each case)."""
    assert not outcome.changed, f"input files changed: {outcome.changed}\n{outcome.stderr}"
    assert outcome.kind == case.expect, (
        f"expected {case.expect}, got {outcome.summary()}\nstdout:\n{outcome.stdout[-2000:]}\n"
        f"stderr:\n{outcome.stderr[-4000:]}")
    if case.expect == "error":
        # One line naming the file: "bopdist: error: FILE[:LINE]: problem" (or an option: "--out X: ...").
        assert len([l for l in outcome.stderr.splitlines() if l.startswith("bopdist: error:")]) == 1
        assert re.match(r"bopdist: error: \S", outcome.message)
    if case.pattern is not None:
        candidates = [outcome.message] if case.expect == "error" else outcome.warnings or [outcome.message]
        assert any(re.search(case.pattern, line) for line in candidates), (
            f"no line matches {case.pattern!r}: {candidates}\nstderr:\n{outcome.stderr[-3000:]}")
    if case.check is not None:
        case.check(tmp, outcome)
