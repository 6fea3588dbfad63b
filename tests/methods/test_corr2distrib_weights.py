"""The committed Corr2Distrib weights: each one loads and is named where the Makefile says it is."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from methods.corr2distrib.model import build_networks, load_checkpoint

REPO = Path(__file__).resolve().parents[2]
WEIGHTS = REPO / "methods" / "corr2distrib" / "weights"


@pytest.mark.parametrize("path", sorted(WEIGHTS.glob("*.pt")), ids=lambda p: p.name)
def test_committed_weights_load_strictly_into_the_networks_their_config_builds(path):
    checkpoint = load_checkpoint(path)
    query, keys = build_networks(checkpoint["config"])
    query.load_state_dict(checkpoint["query"], strict=True)
    keys.load_state_dict(checkpoint["keys"], strict=True)
    assert path.stat().st_size <= 10 * 1024 * 1024  # the repository's limit for one file


def test_every_weights_file_the_makefile_names_is_committed():
    makefile = (REPO / "Makefile").read_text()
    named = set(re.findall(r"methods/corr2distrib/weights/[\w.-]+\.pt", makefile))
    assert named, "the Makefile names no weights"
    missing = sorted(name for name in named if not (REPO / name).exists())
    assert not missing, f"the Makefile names weights that are not in the repository: {missing}"
