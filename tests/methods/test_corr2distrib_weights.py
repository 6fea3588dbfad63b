"""The committed Corr2Distrib weights: each one loads strictly into the networks its config builds, and
the Makefile's fixed weights paths (the starts of its training stages, the bundled file) are there."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from methods.corr2distrib.method import DEFAULT_WEIGHTS
from methods.corr2distrib.model import build_networks, load_checkpoint

REPO = Path(__file__).resolve().parents[2]
WEIGHTS = sorted((REPO / "methods" / "corr2distrib" / "weights").glob("*.pt"))


def test_the_default_weights_are_among_the_committed_ones():
    assert DEFAULT_WEIGHTS.resolve() in [path.resolve() for path in WEIGHTS]


@pytest.mark.parametrize("path", WEIGHTS, ids=lambda p: p.name)
def test_committed_weights_load_strictly_into_the_networks_their_config_builds(path):
    checkpoint = load_checkpoint(path)
    query, keys = build_networks(checkpoint["config"])
    query.load_state_dict(checkpoint["query"], strict=True)
    keys.load_state_dict(checkpoint["keys"], strict=True)
    assert path.stat().st_size <= 10 * 1024 * 1024  # the repository's limit for one file


def test_the_weights_the_makefile_fixes_are_in_the_repository():
    # `NAME := path.pt`: the training stages' committed starts and the bundled file (a `?=` path is the
    # user's to choose, and the Makefile may build it).
    makefile = (REPO / "Makefile").read_text()
    fixed = re.findall(r"^\w+\s*:=\s*(methods/corr2distrib/weights/[\w.-]+\.pt)\s*$", makefile, flags=re.M)
    assert len(fixed) >= 4, fixed
    missing = sorted(name for name in fixed if not (REPO / name).exists())
    assert not missing, f"the Makefile names weights that are not in the repository: {missing}"
