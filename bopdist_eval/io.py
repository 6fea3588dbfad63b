"""Small file helpers shared by every layer: atomic writes and JSON reading with clear errors."""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any


class DataFileError(ValueError):
    """A data file is missing or malformed; the message names the file (and line when known)."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | os.PathLike):
    """A temporary path beside ``path`` to write to; renamed onto ``path`` when the block succeeds.

    An interrupted run never leaves a truncated file that a later run would read as whole. The
    file gets the usual permissions (0666 less the umask), not mkstemp's private 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp_name)
        os.chmod(tmp_name, 0o666 & ~_umask())
        os.replace(tmp_name, path)
    except BaseException:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically (see :func:`atomic_path`)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, content: Any, indent: int | None = 2) -> Path:
    """Serialise ``content`` as JSON and write it atomically (see :func:`atomic_write_text`)."""
    return atomic_write_text(path, json.dumps(content, indent=indent, sort_keys=False) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file; a missing or malformed file raises :class:`DataFileError` naming it."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as handle:
            return json.load(handle)
    except FileNotFoundError:
        raise DataFileError(f"{path}: file not found") from None
    except json.JSONDecodeError as error:
        raise DataFileError(f"{path}:{error.lineno}: invalid JSON ({error.msg})") from None
    except UnicodeDecodeError as error:
        raise DataFileError(f"{path}: not UTF-8 text (byte {error.start}), so not a JSON file") from None
    except RecursionError:
        raise DataFileError(f"{path}: JSON nested too deeply to read (lists or objects inside each other "
                            "thousands of levels deep)") from None


# ----------------------------------------------------------------------------------------------
# Output guards: no command writes over a file it reads, and its output folders are recognisable.

#: The manifest a command leaves in a folder it writes files into: which files it wrote, and whether
#: its last run there finished. Folder expansion (``bopdist score DIR``) skips the files it lists.
MANIFEST_NAME = ".bopdist-outputs.json"


def _resolved(path: str | os.PathLike) -> Path:
    return Path(os.path.abspath(path)).resolve()


def _is_within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_outputs(outputs=(), inputs=(), output_folders=(), option: str = "--out", given=None) -> None:
    """Refuse a command whose outputs would replace what it reads; raises :class:`DataFileError`.

    outputs: the files the command will write; inputs: the files (or folders) it reads;
    output_folders: folders it fills with files whose names are not known in advance (no input
    may lie inside one). Paths are compared resolved (symlinks followed). ``given``: the option's
    value as typed (default: the first output). Refusals read ``--out X: would write over INPUT
    (an input of this command)``; two outputs on one file are refused too.
    """
    outputs = [Path(p) for p in outputs]
    given = (outputs[0] if outputs else "") if given is None else given
    read = {_resolved(p): Path(p) for p in inputs}
    seen: dict[Path, Path] = {}
    for output in outputs:
        real = _resolved(output)
        if real in read:
            raise DataFileError(f"{option} {given}: would write over {read[real]} (an input of this command)")
        if real in seen:
            raise DataFileError(f"{option} {given}: two outputs would go to {output}; give the inputs different names")
        seen[real] = output
    for folder in map(Path, output_folders):
        real_folder = _resolved(folder)
        for real, shown in read.items():
            if _is_within(real, real_folder):
                raise DataFileError(f"{option} {given}: would write into {folder}, which holds {shown} (an input "
                                    "of this command)")


def check_output_folder(folder: str | os.PathLike, option: str | None = "--out") -> None:
    """Refuse an output folder that cannot be one: a regular file, under a regular file, or in a folder
    this process may not write to. ``option`` None: the command's default folder (named as such).

    (A read-only folder is detected with ``os.access``, which is what the OS will answer; root may
    write into a folder chmod made read-only, but not into a read-only file system.)
    """
    folder = Path(folder)
    where = f"{option} {folder}" if option else f"{folder} (the default output folder)"
    hint = "" if option else "; give another with --out"
    if folder.exists() and not folder.is_dir():
        raise DataFileError(f"{where}: is a file, not a folder{hint}")
    _check_creatable(folder, where, hint)


def _check_creatable(path: Path, where: str, hint: str = "") -> None:
    """The nearest existing ancestor of ``path`` (or ``path`` itself) must be a folder this process may
    write into."""
    ancestor = Path(path)
    while not ancestor.exists():  # "/" and "." exist; a path under a regular file does not
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise DataFileError(f"{where}: {ancestor} is a file, not a folder{hint}")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise DataFileError(f"{where}: {ancestor} is read-only (cannot write into it){hint}")


def check_output_file(path: str | os.PathLike, option: str = "--out", replaceable=None, given=None) -> None:
    """Refuse an output file path that cannot be written, or where a file the command did not write lies.

    replaceable(path) -> bool: whether an existing file there may be replaced (e.g. it is a score
    JSON of an earlier run); default: any existing regular file may. ``given``: the option's value
    as typed when ``path`` is one of several outputs it stands for.
    """
    path = Path(path)
    where = f"{option} {path if given is None else given}"
    what = "" if given is None else f" {path}"
    if path.is_dir():
        raise DataFileError(f"{where}:{what} is a folder, not a file")
    if path.exists() and replaceable is not None and not replaceable(path):
        replaced = "is" if given is None else f"would replace {path},"
        raise DataFileError(f"{where}: {replaced} an existing file that this command did not write (not replaced)")
    _check_creatable(path.parent, where)


def read_manifest(folder: str | os.PathLike) -> dict | None:
    """The manifest of an output folder (see :data:`MANIFEST_NAME`), or None when it has none or it
    cannot be read (then nothing in the folder counts as the tool's own)."""
    path = Path(folder) / MANIFEST_NAME
    try:
        manifest = read_json(path)
    except (DataFileError, OSError):
        return None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), list):
        return None
    return manifest


def write_manifest(folder: str | os.PathLike, command: str, files, complete: bool) -> Path:
    """Record in ``folder``'s manifest that ``command`` writes ``files`` (names in ``folder``), kept
    with the names an earlier manifest listed; ``complete`` False marks a run in progress (a
    killed run leaves it so). Deterministic bytes: sorted names, no time stamps.

    A folder holds one manifest, its first writer's (``written_by``, ``complete``, ``files``); another
    command writing files into the same folder (e.g. ``bopdist tables`` its report.html beside the
    scores of ``bopdist score --out DIR/x.json``) gets an entry of its own under ``"others"``
    (``{"bopdist tables": {"complete": ..., "files": [...]}}``), so neither takes the other's files
    for its own (:func:`manifest_files`)."""
    folder = Path(folder)
    written_by = f"bopdist {command}"
    previous = read_manifest(folder) or {"written_by": written_by, "files": []}
    others = previous.get("others") if isinstance(previous.get("others"), dict) else {}
    if previous.get("written_by", written_by) != written_by:
        mine = others.get(written_by) if isinstance(others.get(written_by), dict) else {}
        names = sorted({str(name) for name in mine.get("files") or []} | {str(name) for name in files})
        others = {**others, written_by: {"complete": complete, "files": names}}
        content = {"written_by": previous.get("written_by"), "complete": previous.get("complete", True),
                   "files": previous["files"], "others": dict(sorted(others.items()))}
        return atomic_write_json(folder / MANIFEST_NAME, content)
    names = sorted({str(name) for name in previous["files"]} | {str(name) for name in files})
    content = {"written_by": written_by, "complete": complete, "files": names}
    if others:
        content["others"] = others
    return atomic_write_json(folder / MANIFEST_NAME, content)


def manifest_files(manifest: dict | None, written_by: str | None = None) -> set[str]:
    """The file names a manifest (:func:`read_manifest`) lists: those ``written_by`` (e.g.
    "bopdist tables") wrote, its first writer's or one of its ``"others"`` (see :func:`write_manifest`);
    every command's when None. Empty for no manifest."""
    if manifest is None:
        return set()
    others = manifest.get("others") if isinstance(manifest.get("others"), dict) else {}
    entries = [(manifest.get("written_by"), manifest.get("files"))]
    entries += [(command, entry.get("files")) for command, entry in others.items() if isinstance(entry, dict)]
    return {str(name) for command, names in entries if written_by is None or command == written_by
            for name in (names if isinstance(names, list) else [])}


def incomplete_run_note(folder: str | os.PathLike) -> str | None:
    """A warning for a folder whose manifest says the run writing there did not finish (it was killed:
    its outputs there may be partial, or stale beside new ones), or None."""
    manifest = read_manifest(folder)
    if manifest is None or manifest.get("complete", True) is not False:
        return None
    return (f"{folder}: the last {manifest.get('written_by', 'bopdist')} run writing here did not finish (killed?): "
            f"its outputs here may be partial ({Path(folder) / MANIFEST_NAME} says \"complete\": false)")


def remove_stale_temporaries(path: str | os.PathLike, every_file: bool = False) -> list[Path]:
    """Delete the temporary files :func:`atomic_path` leaves when a run is killed mid-write
    (``.NAME.<random>.tmpSUFFIX``); returns those removed (sorted).

    path: an output file of the command: only the temporaries of that name, beside it, are removed
    (a user's ``.notes.old.tmp`` in the same folder is not). ``every_file``: ``path`` is a folder
    that only the tool writes into, one run at a time (a cache/ or mask/ folder): the temporaries
    of every file in it (not below it) are removed.
    """
    import re

    path = Path(path)
    folder = path if every_file else path.parent
    if every_file:
        temporary = re.compile(r"^\..+\.[a-z0-9_]+\.tmp(\.[A-Za-z0-9]+)?$")
    else:
        temporary = re.compile(rf"^\.{re.escape(path.name)}\.[a-z0-9_]+\.tmp{re.escape(path.suffix)}$")
    if not folder.is_dir():
        return []
    removed = []
    for stale in folder.iterdir():
        if temporary.match(stale.name) and stale.is_file():
            stale.unlink()
            removed.append(stale)
    return sorted(removed)


# ----------------------------------------------------------------------------------------------
# Resumable runs: state files that cannot be used are recomputed, with a warning.


class DataFileWarning(UserWarning):
    """A file the run could not use and worked around (e.g. a corrupt cache entry, recomputed);
    ``bopdist`` shows it as ``bopdist: warning: <message>``. The message names the file."""


def die_with_parent(parent_pid: int) -> None:
    """In a worker process: be killed when the parent process dies (Linux: PR_SET_PDEATHSIG), so that
    a run killed with kill -9 leaves no worker writing beside its rerun; exits at once when the
    parent is already gone. Elsewhere, only that check."""
    import signal
    import sys

    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:
        os._exit(0)


def spawn_pool(workers: int, initializer, state):
    """A ``multiprocessing`` pool of ``workers`` spawned processes (not forked: a GL context or a lock
    of the caller is never inherited) that die with this process (:func:`die_with_parent`) and run
    ``initializer(state)`` first. initializer: a module-level function (it is pickled by name)."""
    import multiprocessing

    return multiprocessing.get_context("spawn").Pool(workers, initializer=_start_worker,
                                                     initargs=(os.getpid(), initializer, state))


def _start_worker(parent_pid: int, initializer, state) -> None:
    die_with_parent(parent_pid)  # a killed run leaves no worker behind to race its rerun
    initializer(state)
