"""``bopdist train METHOD --dataset D``: train a method's networks on a dataset's training split."""

from __future__ import annotations

import importlib
from pathlib import Path

from bopdist_eval.cli_common import add_dataset_arguments


def add_train_parser(commands) -> None:
    import methods

    train = commands.add_parser(
        "train", help="train a method's networks on a dataset's training split (resumable)",
        description="Train METHOD on --dataset's --split (default train_pbr) with a preset; checkpoints, "
                    "losses.csv and losses.png go to --out; rerunning the same command resumes.")
    train.add_argument("method", choices=sorted(methods.TRAINER_MODULES), help="method to train")
    add_dataset_arguments(train, split=False)
    train.add_argument("--split", default="train_pbr", help="training split (default: train_pbr)")
    train.add_argument("--preset", default="cpu", help="training preset (corr2distrib: cpu or paper)")
    train.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                       help="override one training parameter of the preset (VALUE read as JSON); repeatable")
    train.add_argument("--out", default=None, type=Path,
                       help="run folder (default: results/train/<method>_<dataset>_<preset>)")
    train.add_argument("--crops", default=None, type=Path, help="folder of the prepared training crops "
                                                                "(default: <out>/crops)")
    train.add_argument("--install", default=None, type=Path,
                       help="copy the finished model.pt here (e.g. the bundled weights)")
    train.add_argument("--quiet", action="store_true", help="no progress bar")


def run_train(args) -> int:
    import methods

    module = importlib.import_module(methods.TRAINER_MODULES[args.method])
    return module.run_cli(args)
