"""Score several results files against one dataset, sharing loaded models; leaderboards and outputs."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.data.results import ResultName, read_results  # noqa: F401 - ResultName: its old home
from bopdist_eval.evaluate.bop19 import Bop19Params, Bop19Score, score_bop19
from bopdist_eval.evaluate.bop24 import ERROR_TYPES, Bop24Params, Bop24Score, score_bop24
from bopdist_eval.evaluate.distribution import DistributionParams, DistributionScore, score_distribution
from bopdist_eval.gt import GlobalSymmetryGT
from bopdist_eval.evaluate.targets import check_target_rows, detection_images, detection_targets
from bopdist_eval.io import (MANIFEST_NAME, DataFileError, atomic_write_json, atomic_write_text,
                             incomplete_run_note, manifest_files, read_json, read_manifest, remove_stale_temporaries,
                             write_manifest)

def eval_run_config(folder: str | Path) -> Path | None:
    """``folder/config.json`` when it is the config.json of a ``bopdist eval`` run (the folder holds
    that run's outputs: predictions.csv, single.json, distrib.json, ...), else None."""
    from bopdist_eval.evaluate.harness import is_run_config

    config = Path(folder) / "config.json"
    if not config.is_file():
        return None
    try:
        return config if is_run_config(read_json(config)) else None
    except (DataFileError, OSError):
        return None


def scan_results_paths(paths) -> tuple[list[Path], list[str]]:
    """Files as given; a folder stands for the ``*.csv`` results files in it (sorted), without the
    hidden ones (``.X.csv.<random>.tmp.csv``: a temporary file left by a killed write) and those
    the tool wrote there itself (listed in the folder's :data:`~bopdist_eval.io.MANIFEST_NAME`,
    e.g. ``leaderboard.csv`` and the per-object tables of ``bopdist score DIR --out DIR2``).

    The files of a ``bopdist eval`` run folder (its config.json is an eval run's, :func:`eval_run_config`:
    predictions.csv is that run's output, scored already) are skipped too. ``.csv`` matches in any case
    (``X.CSV``).

    Returns (paths, notes): one note per folder and reason, naming the files skipped, and one for a
    folder whose manifest says the run writing there did not finish (a killed run: partial outputs).
    """
    out, notes = [], []
    for path in map(Path, paths):
        if path.is_dir():
            found, hidden, own, run_files = [], [], [], []
            manifest = read_manifest(path)
            listed = manifest_files(manifest)
            run_config = eval_run_config(path)
            for candidate in sorted(path.iterdir()):
                if candidate.suffix.lower() != ".csv":
                    continue
                if candidate.name.startswith("."):
                    hidden.append(candidate.name)
                elif candidate.name in listed:
                    own.append(candidate.name)
                elif run_config is not None:
                    run_files.append(candidate.name)
                else:
                    found.append(candidate)
            folder_notes = []
            incomplete = incomplete_run_note(path)
            if incomplete:
                folder_notes.append(incomplete)
            if hidden:
                folder_notes.append(f"{path}: skipped {', '.join(hidden)}: hidden files (e.g. temporary files left "
                                    "by an interrupted run), not results files")
            if own:
                folder_notes.append(f"{path}: skipped {', '.join(own)}: outputs of "
                                    f"{manifest.get('written_by', 'bopdist')} (listed in {path / MANIFEST_NAME}), "
                                    "not results files")
            if run_files:
                folder_notes.append(f"{path}: skipped {', '.join(run_files)}: files of a bopdist eval run "
                                    f"({run_config} is an eval run's config.json), not results files; give a file "
                                    "by its path to score it")
            if not found:
                # The notes say why each .csv was skipped; with nothing left they are the error's reason.
                reasons = "; ".join(note.removeprefix(f"{path}: ") for note in folder_notes if note != incomplete)
                raise DataFileError(f"{path}: folder holds no .csv results file" + (f" ({reasons})" if reasons else ""))
            notes.extend(folder_notes)
            out.extend(found)
        elif path.exists():
            out.append(path)
        else:
            raise DataFileError(f"{path}: results file not found")
    return out, notes


def score_files(paths, dataset: BopDataset, protocol: str = "bop19", strict: bool = True,
                progress: bool = True, bop19_params: Bop19Params = Bop19Params(),
                distribution_params: DistributionParams = DistributionParams(), gt_source=None,
                bop24_params: Bop24Params = Bop24Params()):
    """Score each file; returns (scores, leaderboard DataFrame sorted by rank).

    protocol: "bop19" (single pose, recalls and AR), "bop24" (6D detection, mAP; the dataset's
    targets file: image targets) or "distribution" (precision/recall);
    gt_source: the GT side (default: the global symmetries, :class:`GlobalSymmetryGT`).
    """
    scores_by_gt, _ = compare_gt_sources(paths, dataset, {"gt": gt_source or GlobalSymmetryGT(dataset)}, protocol,
                                         strict, progress, bop19_params, distribution_params, bop24_params)
    return scores_by_gt["gt"], leaderboard(scores_by_gt["gt"])


def compare_gt_sources(paths, dataset: BopDataset, gt_sources: dict, protocol: str = "bop19", strict: bool = True,
                       progress: bool = True, bop19_params: Bop19Params = Bop19Params(),
                       distribution_params: DistributionParams = DistributionParams(),
                       bop24_params: Bop24Params = Bop24Params()):
    """Score each file under several GT sources (read once): ({label: [scores]}, side-by-side table).

    gt_sources: {label: GTSource}, e.g. {"bop": GlobalSymmetryGT(d), "bop-distrib": DistribGT(d)}.
    The table has one row per file: the headline numbers and the rank under each GT source, and
    the rank change of the last source against the first (positive = moved up).
    """
    scores_by_gt = {label: [] for label in gt_sources}
    # BOP'24: a row can score when it is for an object of a target image's GT.
    targets = detection_targets(detection_images(dataset, bop24_params.visib_gt_min)) if protocol == "bop24" else None
    for path in tqdm(list(paths), desc=f"scoring ({protocol})", unit="file", disable=not progress):
        results = read_results(path, strict=strict, known_obj_ids=set(dataset.obj_ids))
        problem = check_target_rows(results, dataset, strict, targets)  # strict: error; lenient: the scores' issue
        vsd_cache = {}  # VSD does not depend on the GT source: rendered once per file
        for label, gt_source in gt_sources.items():
            if protocol == "bop24":
                scores_by_gt[label].append(score_bop24(results, dataset, gt_source, bop24_params,
                                                       target_problem=problem))
            elif protocol == "bop19":
                scores_by_gt[label].append(score_bop19(results, dataset, gt_source, bop19_params,
                                                       target_problem=problem, vsd_cache=vsd_cache))
            else:
                scores_by_gt[label].append(score_distribution(results, dataset, gt_source, distribution_params,
                                                              target_problem=problem))
    return scores_by_gt, side_by_side(scores_by_gt)


def side_by_side(scores_by_gt: dict) -> pd.DataFrame:
    """Headline numbers and ranks of the same files under several GT sources, best first (last source)."""
    frames = []
    labels = list(scores_by_gt)
    for label in labels:
        board = leaderboard(scores_by_gt[label])
        if board.empty or "bop24_mAP" in board:  # BOP'24 scores are under one GT only
            return board
        keep = ["method", "rank", "AR", "AR_MSSD", "AR_MSPD", "AR_VSD"] if "AR" in board else \
            ["method", "rank", "P_MPD", "R_MPD", "P_MSD", "R_MSD", "rank_score"]
        board = board[[c for c in keep if c in board]].set_index("method")
        frames.append(board.add_suffix(f" [{label}]"))
    table = pd.concat(frames, axis=1).reset_index()
    if len(labels) > 1:
        table["rank change"] = table[f"rank [{labels[0]}]"] - table[f"rank [{labels[-1]}]"]
    return table.sort_values(f"rank [{labels[-1]}]", kind="stable").reset_index(drop=True)


def leaderboard(scores) -> pd.DataFrame:
    """One row per results file, best first, with a 1-based rank."""
    rows = []
    key = "AR"
    for score in scores:
        if isinstance(score, Bop24Score):
            found = score.reference_scores()
            row = {"method": score.name, "bop24_mAP": found.pop("bop24_mAP"),
                   **{f"bop24_mAP_{name}": found.pop(f"bop24_mAP_{name}") for name in ("mssd", "mspd", "mssd_mm")},
                   "bop24_average_time_per_image": found.pop("bop24_average_time_per_image"),
                   "skipped_rows": score.skipped_rows, **found}  # then the bop25_* aliases
            key = "bop24_mAP"
        elif isinstance(score, Bop19Score):
            row = {"method": score.name, "AR": score.AR}
            row.update({f"AR_{name.upper()}": m.AR for name, m in score.metrics.items()})
            row["skipped_rows"] = score.skipped_rows
            key = "AR"
        else:
            row = {"method": score.name, "P_MPD": score.P("mpd"), "R_MPD": score.R("mpd"),
                   "P_MSD": score.P("msd"), "R_MSD": score.R("msd"), "rank_score": score.rank_score,
                   "instances": len(score.instances), "skipped_rows": score.skipped_rows}
            key = "rank_score"
        rows.append(row)
    table = pd.DataFrame(rows)
    if table.empty:
        return table
    table = table.sort_values(key, ascending=False, kind="stable").reset_index(drop=True)
    table.insert(0, "rank", table[key].rank(ascending=False, method="min").astype(int))
    return table


def write_score(score, out_json: Path) -> list[Path]:
    """OUT.json plus a CSV beside it (per-object table) — both written atomically.

    The JSON's ``"seconds"`` is the scoring's wall time, kept on purpose: it is the one field in which
    a rerun after kill -9 differs from an uninterrupted run (tests/robustness/test_kill_score.py sets
    it aside)."""
    out_json = Path(out_json)
    atomic_write_json(out_json, score.to_dict())
    csv_path = out_json.with_suffix(".csv")
    if isinstance(score, Bop24Score):
        table = score.per_object_thresholds()
    elif isinstance(score, Bop19Score):
        frames = []
        for name, metric in score.metrics.items():
            frame = metric.per_object.copy()
            frame.insert(0, "metric", name.upper())
            frames.append(frame)
        table = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    else:
        table = score.per_object()
    atomic_write_text(csv_path, table.to_csv(index=False))
    return [out_json, csv_path]


LEADERBOARD_NAME = "leaderboard.csv"

#: The columns of the tables :func:`write_outputs` writes as leaderboard.csv (:func:`leaderboard`, with
#: "dataset" for several datasets, and :func:`side_by_side`, as "NAME [GT label]"), besides AR_<METRIC>.
_BOARD_COLUMNS = {"rank", "method", "dataset", "AR", "P_MPD", "R_MPD", "P_MSD", "R_MSD", "rank_score", "instances",
                  "skipped_rows", "rank change", "bop24_mAP", "bop25_mAP", "bop25_mAP_mm",
                  "bop24_average_time_per_image", *(f"bop24_mAP_{name}" for name in ERROR_TYPES)}


def is_json_out(out: Path) -> bool:
    """Whether ``--out`` names one JSON file (OUT.json, any case: M.JSON) rather than a folder."""
    return Path(out).suffix.lower() == ".json"


def is_leaderboard_header(columns: list[str]) -> bool:
    """Whether a CSV header is one of a leaderboard.csv this tool writes (a user's ``method,rank_note`` is not)."""
    names = [re.sub(r" \[[^\]]*\]$", "", column) for column in columns]
    return ("method" in names and "rank" in names
            and all(name in _BOARD_COLUMNS or re.fullmatch(r"AR_[A-Z]+", name) for name in names))


#: The figure :func:`write_outputs` writes beside a score's JSON when given a figure writer
#: (BOP'24: the per-object precision/recall curves), as the suffix of that JSON's name.
FIGURE_SUFFIX = ".png"


#: The page :func:`write_outputs` writes beside a leaderboard when given a page writer.
PAGE_NAME = "report.html"


def output_paths(names, out: Path, figures: bool = False, page: bool = False) -> list[Path]:
    """The files :func:`write_outputs` writes for results files named ``names`` (their stems): one
    with ``OUT.json``: OUT.json, OUT.csv (and OUT.png with ``figures``); else OUT/<name>.json,
    OUT/<name>.csv (OUT/<name>.png) each, OUT/leaderboard.csv (and OUT/report.html with ``page``)."""
    out = Path(out)
    names = list(names)
    suffixes = (".json", ".csv", FIGURE_SUFFIX) if figures else (".json", ".csv")
    if len(names) == 1 and is_json_out(out):
        return [out.with_suffix(suffix) if suffix != ".json" else out for suffix in suffixes]
    board = [out / LEADERBOARD_NAME] + ([out / PAGE_NAME] if page else [])
    return [out / f"{name}{suffix}" for name in names for suffix in suffixes] + board


def replaceable_output(path: Path) -> bool:
    """Whether an existing file at an output path of :func:`write_outputs` is one this command wrote
    (and may replace): listed in its folder's manifest written by ``bopdist score``/``score-distrib``, a
    score JSON, the per-object CSV beside one, or a leaderboard with the columns this tool writes
    (outputs of runs from before the manifest). Nothing in a ``bopdist eval`` run folder
    (:func:`eval_run_config`) is: its single.json and distrib.json are that run's outputs."""
    path = Path(path)
    if eval_run_config(path.parent) is not None:  # eval's single.json/distrib.json look like score JSONs
        return False
    manifest = read_manifest(path.parent)
    if path.name in manifest_files(manifest):
        return path.name in (manifest_files(manifest, "bopdist score")
                             | manifest_files(manifest, "bopdist score-distrib"))
    if is_json_out(path):
        return _is_score_json(path)
    if path.name == LEADERBOARD_NAME:  # a leaderboard or a GT-source comparison table
        with open(path, encoding="utf-8", errors="replace") as handle:
            columns = handle.readline().rstrip("\r\n").split(",")
        return is_leaderboard_header(columns)
    return path.suffix in (".csv", FIGURE_SUFFIX) and _is_score_json(path.with_suffix(".json"))


def _is_score_json(path: Path) -> bool:
    try:
        content = read_json(path)
    except (DataFileError, OSError, UnicodeDecodeError):
        return False
    return isinstance(content, dict) and ({"mspd", "mssd"} <= set(content) or {"mpd", "msd"} <= set(content))


def write_outputs(scores, board: pd.DataFrame, out: Path, command: str = "score", figure=None,
                  page=None) -> list[Path]:
    """One file: OUT.json + OUT.csv; several: OUT/ gets <name>.json (+ .csv) each and leaderboard.csv.

    figure: a callable ``figure(score, path)`` that writes a score's figure (atomically) to ``path``,
    OUT.png / OUT/<name>.png beside its JSON (the report layer draws it; default: no figure).
    page: a callable ``page(board, entries, path)`` that writes the leaderboard's page
    (atomically) to OUT/report.html, after the per-file scores and before leaderboard.csv, from the
    board and ``entries``: (name, the score's JSON content as read back from OUT/<name>.json, its
    figure's path or None) per score (the report layer renders it; default: no page; never for one
    OUT.json).

    The folder's manifest (:data:`~bopdist_eval.io.MANIFEST_NAME`) lists these files, so that
    ``bopdist score`` on that folder skips them, and says ``"complete": false`` until every file is
    written; the leaderboard and page of an earlier run are removed first and the new ones written
    last (the leaderboard the very last), so a killed run never leaves new per-file scores beside a
    stale leaderboard or page. Temporary files a killed run left for these outputs are removed.
    """
    out = Path(out)
    planned = output_paths([score.name for score in scores], out, figures=figure is not None, page=page is not None)
    folder = planned[0].parent
    for path in [*planned, folder / MANIFEST_NAME]:
        remove_stale_temporaries(path)
    write_manifest(folder, command, [path.name for path in planned], complete=False)
    if len(scores) == 1 and is_json_out(out):
        written = write_score(scores[0], out)
        if figure is not None:
            written.append(figure(scores[0], out.with_suffix(FIGURE_SUFFIX)))
    else:
        (out / LEADERBOARD_NAME).unlink(missing_ok=True)
        if page is not None:
            (out / PAGE_NAME).unlink(missing_ok=True)  # listed as this command's: checked before any scoring
        written, entries = [], []
        for score in scores:
            json_path = out / f"{score.name}.json"
            written += write_score(score, json_path)
            figure_path = None
            if figure is not None:
                figure_path = figure(score, out / f"{score.name}{FIGURE_SUFFIX}")
                written.append(figure_path)
            entries.append((score.name, read_json(json_path), figure_path))  # the page shows what was written
        if page is not None:
            written.append(page(board, entries, out / PAGE_NAME))
        written.append(atomic_write_text(out / LEADERBOARD_NAME, board.to_csv(index=False)))
    write_manifest(folder, command, [path.name for path in planned], complete=True)
    return written
