"""What the ``bopdist`` subcommands share: dataset options, and opening a dataset with its warnings shown."""

from __future__ import annotations

import contextlib
import sys
import warnings

from bopdist_eval.data.datasets import BopDataset


def add_dataset_arguments(parser, split: bool = True) -> None:
    """The command-line options that pick a BOP dataset: --dataset, --split, --bop-path, --model-type."""
    parser.add_argument("--dataset", default="tless", help="dataset name (default: tless)")
    if split:
        parser.add_argument("--split", default="test", help="split (default: test)")
    parser.add_argument("--bop-path", default=None, help="BOP datasets root (default: $BOP_PATH)")
    parser.add_argument("--model-type", default=None, help="models_<type> folder (default: eval, else cad)")


def open_dataset(bop_path, name: str, split: str = "test", model_type: str | None = None, **options) -> BopDataset:
    """A BopDataset; its warnings (e.g. CAD models used as evaluation models) go to stderr as one line each."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dataset = BopDataset(bop_path, name, split, model_type=model_type, **options)
    for warning in caught:
        print(f"bopdist: warning: {warning.message}", file=sys.stderr)
    return dataset


def method_parameters(items: list[str], config_path=None) -> dict:
    """``--param KEY=VALUE`` options (VALUE read as JSON, else kept as text) over a ``--config``
    JSON file's parameters. Raises ValueError naming a malformed option."""
    import json

    params = {}
    if config_path is not None:
        from bopdist_eval.io import read_json

        params.update(read_json(config_path))
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--param {item}: expected KEY=VALUE")
        try:
            params[key] = json.loads(value)
        except json.JSONDecodeError:
            params[key] = value
    return params


@contextlib.contextmanager
def file_warnings_as_lines():
    """Within the block, each :class:`~bopdist_eval.io.DataFileWarning` (a file a run could not use and
    worked around, e.g. a corrupt cache entry it recomputes) is printed at once as one line
    ``bopdist: warning: <message>`` on stderr; other warnings are shown as before."""
    from bopdist_eval.io import DataFileWarning

    with warnings.catch_warnings():
        warnings.simplefilter("always", DataFileWarning)  # every file, not once per code location
        previous = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, DataFileWarning):
                print(f"bopdist: warning: {message}", file=sys.stderr)
            else:
                previous(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        yield
