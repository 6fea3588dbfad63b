"""The ``bopdist`` command: a thin layer over the Python API, one module per subcommand.

Each subcommand module has ``add_parser(commands)``, which adds its parser(s) and sets
``run=<its run(args) -> int>`` as the parser's default; :func:`run` calls the one the command line
picked. A subcommand reports an error the user can fix by raising :class:`CommandError` (or by
letting a DataFileError, ResultsFileError, MethodError or RendererError through); :func:`main`
prints each as one line ``bopdist: error: MESSAGE`` and exits 2.
"""

from __future__ import annotations

import argparse
import os
import sys

from bopdist_eval._version import __version__
from bopdist_eval.cli import (annotate, eval, gt_info, methods, score, sensitivity, sweep, symmetries, synth,
                              tables, train)
from bopdist_eval.cli import symmetry_figures
from bopdist_eval.cli.common import CommandError, file_warnings_as_lines
from bopdist_eval.data.results import ResultsFileError
from bopdist_eval.io import DataFileError
from bopdist_eval.render.types import RendererError

#: The subcommand modules, in the order of ``bopdist --help`` (score adds score and score-distrib).
SUBCOMMANDS = (score, eval, sweep, methods, train, tables, synth, gt_info, symmetries, annotate, symmetry_figures,
               sensitivity)

#: What main() reports as one line and exit 2 (api.MethodError is a DataFileError).
USER_ERRORS = (CommandError, DataFileError, ResultsFileError, RendererError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bopdist", description="Evaluation of 6D object pose distributions.")
    parser.add_argument("--version", action="version", version=f"bopdist {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_parser(commands)
    return parser


def run(argv=None) -> int:
    """Parse ``argv`` and run its subcommand (errors propagate; see :func:`main`)."""
    args = build_parser().parse_args(argv)
    return args.run(args)


def main(argv=None) -> int:
    try:
        with file_warnings_as_lines():
            return run(argv)
    except USER_ERRORS as error:
        print(f"bopdist: error: {error}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (`bopdist methods | head`): stop, quietly, as `cat` does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        return 141
    except OSError as error:  # the file system refused (read-only, no space, not a folder, ...): one line
        where = error.filename2 or error.filename or "bopdist"  # a rename: its target, the file a user knows
        print(f"bopdist: error: {where}: {error.strerror or error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bopdist: interrupted", file=sys.stderr)
        return 130


__all__ = ["CommandError", "build_parser", "main", "run"]
