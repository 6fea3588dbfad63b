import json

import pytest

from bopdist_eval.io import (DataFileError, atomic_write_json, atomic_write_text, manifest_files, read_json,
                             read_manifest, write_manifest)


def test_atomic_write_replaces_whole_files_and_leaves_no_temporaries(tmp_path):
    path = tmp_path / "sub" / "out.json"
    atomic_write_json(path, {"a": 1})
    atomic_write_json(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 2}
    assert [p.name for p in path.parent.iterdir()] == ["out.json"]


def test_interrupted_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "out.txt"
    atomic_write_text(path, "complete\n")

    def fail(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr("os.replace", fail)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(path, "partial")
    assert path.read_text() == "complete\n" and len(list(tmp_path.iterdir())) == 1


def test_read_json_errors_name_file_and_line(tmp_path):
    with pytest.raises(DataFileError, match="file not found"):
        read_json(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{\n "a": 1,\n}\n')
    with pytest.raises(DataFileError, match=r"bad.json:3: invalid JSON"):
        read_json(bad)


def test_atomic_writes_get_the_usual_permissions(tmp_path):
    import os
    import stat

    from bopdist_eval.io import atomic_write_bytes

    old = os.umask(0o022)
    try:
        path = atomic_write_bytes(tmp_path / "out.bin", b"abc")
    finally:
        os.umask(old)
    assert path.read_bytes() == b"abc"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]  # no temporary file left


def test_stale_temporaries_of_one_output_or_of_a_tool_folder(tmp_path):
    from bopdist_eval.io import remove_stale_temporaries

    own = tmp_path / ".predictions.csv.k3j9x2ab.tmp.csv"
    others = [tmp_path / ".notes.old.tmp", tmp_path / ".other.csv.k3j9x2ab.tmp.csv", tmp_path / "predictions.csv",
              tmp_path / ".predictions.csv.k3j9x2ab.tmp.json"]
    for path in [own, *others]:
        path.write_text("x")
    assert remove_stale_temporaries(tmp_path / "predictions.csv") == [own]
    assert all(path.exists() for path in others)
    assert remove_stale_temporaries(tmp_path / "missing" / "a.json") == []
    cache = tmp_path / "cache"
    cache.mkdir()
    stale = [cache / ".000001_000000.json.x1y2z3w4.tmp.json", cache / ".a.png.q1w2e3r4.tmp.png"]
    for path in [*stale, cache / "000001_000000.json"]:
        path.write_text("x")
    assert remove_stale_temporaries(cache, every_file=True) == sorted(stale)
    assert [p.name for p in cache.iterdir()] == ["000001_000000.json"]


def test_a_second_command_in_a_folder_gets_its_own_manifest_entry(tmp_path):
    """score writes x.json, then tables its report.html into the same folder: each keeps its own files,
    and the first writer's entry (what older readers look at) is unchanged."""
    write_manifest(tmp_path, "score", ["x.json", "x.csv"], complete=True)
    write_manifest(tmp_path, "tables", ["report.html"], complete=False)
    write_manifest(tmp_path, "tables", ["report.html"], complete=True)
    write_manifest(tmp_path, "score", ["y.json"], complete=True)
    manifest = read_manifest(tmp_path)
    assert manifest == {"written_by": "bopdist score", "complete": True, "files": ["x.csv", "x.json", "y.json"],
                        "others": {"bopdist tables": {"complete": True, "files": ["report.html"]}}}
    assert manifest_files(manifest, "bopdist tables") == {"report.html"}
    assert manifest_files(manifest, "bopdist score") == {"x.csv", "x.json", "y.json"}
    assert manifest_files(manifest) == {"x.csv", "x.json", "y.json", "report.html"}
    assert manifest_files(None) == set()
