"""The HTML page of the report (``bopdist tables`` and ``bopdist score DIR --out``), without a browser: the
leaderboards of the protocols present, best values, reported rows, escaping, alt texts, self-containment,
the image crops the harness keeps (and a run folder without them), the manifest and no-overwrite rules."""

from __future__ import annotations

import json
import re
import shutil
from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from bopdist_eval.data.instance_crops import CROPS_FOLDER, read_crops
from bopdist_eval.data.instance_records import most_ambiguous, read_instance_records
from bopdist_eval.evaluate.crops import CropParams, crop_image
from bopdist_eval.evaluate.harness import EvalParams, run_evaluation
from bopdist_eval.io import DataFileError, read_manifest
from bopdist_eval.report.build import ReportParams, write_report
from bopdist_eval.report.formats import to_html
from bopdist_eval.report.runs import load_runs
from bopdist_eval.report.tables import distribution_table, gt_comparison_table
from tests.conftest import make_tiny_dataset
from tests.report.helpers import FixedPoses, distrib_json, make_run, single_json, with_images


class Page(HTMLParser):
    """What the tests look at in a page: tags with their attributes, the text, tables by id."""

    def __init__(self, text: str):
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)

    def all(self, tag: str) -> list[dict]:
        return [attrs for name, attrs in self.tags if name == tag]

    @property
    def plain(self) -> str:
        return " ".join(" ".join(self.text).split())


def _table(text: str, table_id: str) -> str:
    """The HTML of the table with ``id``."""
    found = re.search(rf'<table[^>]*id="{table_id}".*?</table>', text, re.S)
    assert found, f"no table {table_id}"
    return found.group(0)


def _rows(table_html: str) -> list[str]:
    return re.findall(r"<tr[^>]*>.*?</tr>", table_html.split("<tbody>", 1)[1], re.S)


NASTY = '<script>alert("x")</script> & co'


@pytest.fixture
def run_folders(tiny_dataset, tmp_path):
    with_images(tiny_dataset)
    return [run_evaluation(FixedPoses(name), tiny_dataset, tmp_path / "runs" / folder, EvalParams(),
                           progress=False).out_dir
            for folder, name in (("a", "distrib-method"), ("b", "single-method"))]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Two run folders of the tiny dataset (the second labelled with HTML in its name) and their report
    with the published rows, made once for the tests that only read the page."""
    root = tmp_path_factory.mktemp("html")
    dataset = make_tiny_dataset(root)
    with_images(dataset)
    folders = [run_evaluation(FixedPoses(name), dataset, root / "runs" / folder, EvalParams(), progress=False).out_dir
               for folder, name in (("a", "distrib-method"), ("b", "single-method"))]
    runs = load_runs(folders, {str(folders[1]): NASTY})
    summary = write_report(runs, root / "out", None, ReportParams(bootstrap=20, so3_instances=1, reported=True))
    return folders, runs, summary, (root / "out" / "report.html").read_text()


def _report(run_folders, out, labels=None, **params):
    params = {"bootstrap": 0, "so3_instances": 1, **params}
    summary = write_report(load_runs(run_folders, labels), out, None, ReportParams(**params))
    return summary, (out / "report.html").read_text()


def test_the_harness_keeps_crops_of_the_instances_the_report_draws(run_folders):
    a, _ = run_folders
    crops = read_crops(a)
    table = read_instance_records(a).table
    picked = most_ambiguous(table, CropParams().count)
    assert list(crops.crops) == [(int(r.scene_id), int(r.im_id), int(r.gt_id)) for r in picked.itertuples()]
    # The report's SO(3) instances (its first k) are the first k of the crops: one rule.
    first = most_ambiguous(table, 2)[["scene_id", "im_id", "gt_id"]].to_numpy()
    assert [tuple(r) for r in first] == list(crops.crops)[:2]
    crop = crops.get(1, 0, 0)
    assert crop.outlines == ("box",) and crop.box == (300, 200, 100, 100)  # the tiny dataset has no masks
    with Image.open(crop.path) as image:
        assert max(image.size) == CropParams().size and image.mode == "RGB"
    manifest = read_manifest(a / CROPS_FOLDER)
    assert manifest["written_by"] == "bopdist eval" and manifest["complete"] is True
    assert sorted(manifest["files"]) == sorted([c.path.name for c in crops.crops.values()] + ["crops.json"])


def test_crops_outline_the_gt_masks(tiny_dataset, tmp_path):
    """With mask_visib/ and mask/ in the scene, both outlines are drawn (yellow over cyan)."""
    with_images(tiny_dataset)
    scene = tiny_dataset.scene_path(1)
    for folder, (top, bottom) in (("mask", (200, 300)), ("mask_visib", (250, 300))):
        (scene / folder).mkdir()
        for gt_id in range(3):
            mask = np.zeros((540, 720), dtype=np.uint8)
            mask[top:bottom, 300:400] = 255
            Image.fromarray(mask).save(scene / folder / f"000000_{gt_id:06d}.png")
    run = run_evaluation(FixedPoses("distrib-method"), tiny_dataset, tmp_path / "run", EvalParams(crops=CropParams(2)),
                         progress=False).out_dir
    crops = read_crops(run)
    assert len(crops.crops) == 2 and all(c.outlines == ("mask", "mask_visib") for c in crops.crops.values())
    with Image.open(crops.get(1, 0, 0).path) as image:
        pixels = np.asarray(image).reshape(-1, 3).astype(int)
    for colour in ((255, 215, 0), (0, 200, 255)):  # anti-aliased lines: near the colour
        assert np.sum(np.abs(pixels - colour).sum(axis=1) < 90) > 20, colour
    config = json.loads((run / "config.json").read_text())
    assert config["harness"]["crops"] == {"count": 2, "size": 256, "margin": 0.25}


def test_crop_image_keeps_the_box_inside_a_square_region():
    image = np.full((100, 200, 3), 40, dtype=np.uint8)
    crop, region, outlines = crop_image(image, [180, 10, 20, 30], {}, CropParams(size=64))
    # side: 30 + 2 x 0.25 x 30 = 45; centred on the box (y 25), shifted left to stay inside (x 155 = 200 - 45).
    assert region == (155, 2, 200, 47) and crop.shape == (64, 64, 3) and outlines == ["box"]


def test_a_crops_folder_of_someone_else_is_refused(tiny_dataset, tmp_path):
    with_images(tiny_dataset)
    (tmp_path / "run" / CROPS_FOLDER).mkdir(parents=True)
    (tmp_path / "run" / CROPS_FOLDER / "mine.png").write_bytes(b"x")
    with pytest.raises(DataFileError, match=r"crops: an existing folder that bopdist eval did not write"):
        run_evaluation(FixedPoses("distrib-method"), tiny_dataset, tmp_path / "run", EvalParams(), progress=False)


def test_tables_page_leaderboards_best_marks_reported_rows_and_sections(built):
    folders, runs, summary, text = built
    assert folders[0].parent.parent / "out" / "report.html" in summary.written
    page = Page(text)
    assert text.startswith("<!DOCTYPE html>") and '<html lang="en">' in text
    distribution = _table(text, "table-distribution")
    rows = _rows(distribution)
    assert len(rows) == 2 + 3  # two runs, three published rows
    reported = [row for row in rows if 'class="reported"' in row]
    assert len(reported) == 3 and all('class="badge"' in row and ">reported<" in row for row in reported)
    # Best P_MPD of the measured and published rows: bold, with a hidden "(best)" for screen readers.
    frame = distribution_table(runs, reported=True).frame
    best = f"{frame['P_MPD'].max():.3f}"
    assert re.search(rf'<td class="num best" data-value="[^"]+"><strong>{best}</strong><span class="visually-hidden">'
                     r' \(best\)</span>', distribution)
    # Sortable headers: data-sort on each, rank sorted ascending as written; numbers carry data-value.
    assert re.search(r'<th scope="col" class="num"[^>]*data-sort="number"[^>]*aria-sort="ascending">rank</th>',
                     distribution)
    assert 'data-sort="number" data-first="descending">P<sub>MPD</sub>' in distribution
    # Bootstrap intervals beside the measured numbers: "0.xyz [0.ab, 0.cd]".
    assert len(re.findall(r'\d\.\d{3}(</strong><span class="visually-hidden"> \(best\)</span>)? <span class="ci"'
                          r'[^>]*>\[\d\.\d\d, \d\.\d\d\]</span>', distribution)) == 2 * 5
    assert "table-bop19" in text and "table-bop24" not in text  # no BOP'24 score given
    # A section per method, linked from the leaderboard, with its tables, curves and SO(3) plot beside a crop.
    for name, anchor in (("distrib-method", "method-distrib-method"), (NASTY, "method-script-alert-x-script-co")):
        assert f'<a href="#{anchor}">' in distribution
        section = text.split(f'<section class="method" id="{anchor}"', 1)[1].split("</section>", 1)[0]
        assert "Per object" in section and "Per visibility" in section
        assert "Precision and recall vs threshold" in section
        assert re.search(r'<div class="instance"><figure class="crop">.*?</figure><figure class="so3">', section)
    assert "Most ambiguous instances" in page.plain and "No image crop" not in text


def test_tables_page_is_self_contained_with_alt_texts(built):
    text = built[3]
    page = Page(text)
    images = page.all("img")
    # P/R curves (every method, then each), recall curves, the published ablation, per method an SO(3) plot and a crop
    assert len(images) == 1 + 2 + 1 + 1 + 2 * 2
    assert all(img["src"].startswith("data:image/png;base64,") for img in images)
    assert all(len(img.get("alt", "").strip()) > 20 for img in images)
    assert all(int(img["width"]) > 0 and int(img["height"]) > 0 for img in images)
    assert not re.search(r'(src|href)="(https?:)?//', text) and "<link" not in text
    assert len(page.all("script")) == 1 and not [s for s in page.all("script") if "src" in s]
    assert "max-width: 1280px" in text and "overflow-x: auto" in text


def test_names_from_files_are_escaped(built):
    text = built[3]
    assert "<script>alert" not in text
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; co" in text
    assert len(Page(text).all("script")) == 1


def test_a_run_folder_without_crops_gets_a_note_not_an_error(run_folders):
    from bopdist_eval.report.html import _crop_block

    a, b = run_folders
    shutil.rmtree(a / CROPS_FOLDER)
    (b / CROPS_FOLDER / "crops.json").write_text("{not json")
    without, damaged = load_runs([a, b])
    assert without.crops is None and without.crops_problem is None
    assert damaged.crops is None
    assert re.match(rf"{b / CROPS_FOLDER / 'crops.json'}:1: invalid JSON", damaged.crops_problem)
    assert "No image crop in this run folder: rerun <code>bopdist eval</code>" in _crop_block(without, 1, 0, 0, 1)
    assert "No image crop: " in _crop_block(damaged, 1, 0, 0, 1) and "invalid JSON" in _crop_block(damaged, 1, 0, 0, 1)


def test_score_files_leaderboards_bop24_and_gt_sources(tmp_path):
    """Score JSONs stand in for runs: a --compare score (with "bop_gt") gives the GT comparison with rank
    changes; a BOP'24 score its leaderboard."""
    root = tmp_path / "scores"
    root.mkdir()
    for method, (distrib_ar, bop_ar) in {"a": (0.9, 0.5), "b": (0.6, 0.7)}.items():
        single = {**single_json(distrib_ar, distrib_ar), "bop_gt": {**single_json(bop_ar, bop_ar), "gt": "bop"}}
        (root / f"{method}_tless-test.json").write_text(json.dumps(single))
        detection = {"protocol": "bop24", "bop24_mAP": 0.4 if method == "a" else 0.5, "bop24_mAP_mssd": 0.4,
                     "bop24_mAP_mspd": 0.45, "bop24_mAP_mssd_mm": 0.3, "bop24_average_time_per_image": 1.25,
                     "gt": "bop", "skipped_rows": 0, "mssd": {"objects": {"1": {"AP": 0.4, "targets": 3,
                                                                                 "estimates": 4}}},
                     "mspd": {"objects": {"1": {"AP": 0.45}}}, "mssd_mm": {"objects": {"1": {"AP": 0.3}}}}
        (root / f"{method}_tless-test-bop24.json").write_text(json.dumps(detection))
    paths = sorted(root.glob("*.json"))
    runs = load_runs(paths, {str(p): p.name.split("_")[0] for p in paths})
    assert [(r.name, r.single is not None, r.detection is not None) for r in runs] == [("a", True, True),
                                                                                        ("b", True, True)]
    comparison = gt_comparison_table(runs, "single")
    assert comparison.frame[["method", "rank [bop]", "rank [bop-distrib]", "rank change"]].values.tolist() == [
        ["a", 2, 1, 1], ["b", 1, 2, -1]]
    write_report(runs, tmp_path / "out", None, ReportParams(bootstrap=0))
    text = (tmp_path / "out" / "report.html").read_text()
    bop24 = _table(text, "table-bop24")
    assert [re.search(r'href="#method-(\w)"', row).group(1) for row in _rows(bop24)] == ["b", "a"]
    assert "1.250" in bop24 and "GT sources compared: BOP&#x27;19 AR" in text
    assert "No image crop" not in text and "A score file, not a run folder" in text


def test_run_folders_under_both_gt_sources_are_compared(tmp_path):
    """Two eval run folders of one configuration, one scored under each GT source: one row, ranked under
    each, with the rank change."""
    folders = []
    for method, values in (("m1", {"bop": 0.5, "bop-distrib": 0.9}), ("m2", {"bop": 0.7, "bop-distrib": 0.6})):
        for gt, value in values.items():
            folder = make_run(tmp_path, f"{method}-{gt}", method, {**distrib_json(value, value, value, value),
                                                                    "gt": gt}, None)
            config = json.loads((folder / "config.json").read_text())
            config["harness"]["gt"] = gt
            (folder / "config.json").write_text(json.dumps(config))
            folders.append(folder)
    runs = load_runs(folders, {str(f): f.name for f in folders})
    table = gt_comparison_table(runs, "distrib")
    assert table.frame[["method", "rank [bop]", "rank [bop-distrib]", "rank change"]].values.tolist() == [
        ["m1-bop-distrib", 2, 1, 1], ["m2-bop-distrib", 1, 2, -1]]
    assert table.frame["rank_score [bop]"].tolist() == pytest.approx([0.5, 0.7])


def test_report_html_joins_the_manifest_and_never_replaces_a_users_page(tmp_path):
    run = make_run(tmp_path, "a", "m1", distrib_json(0.6, 0.8, 0.3, 0.7), single_json(0.8, 0.6))
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.html").write_text("<p>my notes</p>\n")
    with pytest.raises(DataFileError, match=r"out/report\.html: an existing file that bopdist tables did not write"):
        _report([run], out, so3_instances=0)
    assert (out / "report.html").read_text() == "<p>my notes</p>\n" and not (out / "tables").exists()
    (out / "report.html").unlink()
    _report([run], out, so3_instances=0)
    assert read_manifest(out) == {"written_by": "bopdist tables", "complete": True, "files": ["report.html"]}
    first = (out / "report.html").read_bytes()
    _report([run], out, so3_instances=0)  # a rerun replaces its own page, byte for byte the same
    assert (out / "report.html").read_bytes() == first


def test_to_html_hides_empty_columns_and_marks_shading():
    from bopdist_eval.report.tables import ablation_table

    table = ablation_table(None, reported=True)
    text = to_html(table, sortable=False)
    assert "data-sort" not in text and "background-color: rgb(255, 115, 115)" in text  # the darkest, best cells
    assert "τ_corr" in text and text.count('class="reported') == len(table.frame)
    frame = pd.DataFrame({"method": ["m"], "AR": [0.5], "AR_VSD": [np.nan]})
    from bopdist_eval.report.tables import Table

    shown = to_html(Table("t", "c", frame, ["method", "AR", "AR_VSD"], best={"AR": "max", "AR_VSD": "max"}))
    assert "AR<sub>VSD</sub>" not in shown and "AR" in shown


# ----------------------------------------------------------------------------------------------
# bopdist score DIR --out


def _submissions(tiny_dataset, root):
    from tests.conftest import rot_z, write_gt_results

    (root / "subs").mkdir(parents=True)
    write_gt_results(tiny_dataset, root / "subs" / "gt_tless-test.csv")
    write_gt_results(tiny_dataset, root / "subs" / "turned_tless-test.csv", rotation=rot_z(0.5))
    return root / "subs"


def test_score_out_writes_the_leaderboard_page(tiny_dataset, tmp_path, capsys):
    from bopdist_eval.cli import main

    subs = _submissions(tiny_dataset, tmp_path)
    out = tmp_path / "scores"
    assert main(["score", str(subs), "--bop-path", str(tiny_dataset.root), "--out", str(out), "--quiet"]) == 0
    assert f"wrote {out / 'report.html'}" in capsys.readouterr().out
    manifest = read_manifest(out)
    assert "report.html" in manifest["files"] and manifest["complete"] is True
    text = (out / "report.html").read_text()
    board = pd.read_csv(out / "leaderboard.csv")
    rows = _rows(_table(text, "table-leaderboard"))
    assert [re.search(r'href="#method-([\w-]+)"', row).group(1) for row in rows] == board["method"].tolist()
    assert '<strong>1.0000</strong><span class="visually-hidden"> (best)</span>' in rows[0]
    for name in board["method"]:
        assert f'<section class="method" id="method-{name}"' in text
    page = Page(text)
    assert page.all("img") and all(img["alt"] for img in page.all("img"))
    assert "Recall vs threshold, every file" in page.plain
    # A rerun replaces its own page; a user's page in --out is refused before anything is scored.
    assert main(["score", str(subs), "--bop-path", str(tiny_dataset.root), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.html").write_text("<p>my notes</p>\n")
    assert main(["score", str(subs), "--bop-path", str(tiny_dataset.root), "--out", str(mine), "--quiet"]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "report.html, an existing file that this command did not write" in error
    assert sorted(p.name for p in mine.iterdir()) == ["report.html"]


def test_score_out_one_json_writes_no_page(tiny_dataset, tmp_path):
    from bopdist_eval.cli import main

    subs = _submissions(tiny_dataset, tmp_path)
    assert main(["score", str(subs / "gt_tless-test.csv"), "--bop-path", str(tiny_dataset.root), "--out",
                 str(tmp_path / "one.json"), "--quiet"]) == 0
    assert not (tmp_path / "report.html").exists()
    assert "report.html" not in read_manifest(tmp_path)["files"]
