"""Writing output files: checked before the work, written whole or not at all.

``write_atomic`` writes a temporary file beside the target, fsyncs it and renames it over the target,
so no reader (or crash) sees half a file; ``check_output_path`` refuses a bad target in milliseconds,
before the work starts.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

from colonverify.errors import UsageError

INPUT_SUFFIXES = (".onnx", ".pt", ".pth", ".zip", ".json", ".vnnlib", ".gz", ".toml")
"""Files a command reads from the folders it is given (models, sidecars, properties)."""


def refuse_inputs(path: str | Path, option: str, inputs: Sequence[str | Path]) -> None:
    """UsageError if writing ``path`` would overwrite one of the command's own inputs: a file it was given,
    or a model, sidecar or property file inside a folder it was given (``eval M.onnx --csv M.onnx``)."""
    target = Path(path)
    if not target.exists() or target.is_dir():
        return
    resolved = target.resolve()
    for given in inputs:
        source = Path(given).resolve()
        inside = source.is_dir() and source in resolved.parents and resolved.suffix.lower() in INPUT_SUFFIXES
        if resolved == source or inside:
            raise UsageError(f"{option} {path} is one of this command's inputs; write to another path")


def check_output_path(path: str | Path, option: str, create: bool = True) -> Path:
    """Raise UsageError unless ``path`` can be written as a regular file (a FIFO or a device is refused:
    the rename would destroy it). Missing parent folders are created when ``create``; otherwise only their
    nearest existing ancestor is checked, so a run refused on bad input leaves no empty folders behind."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{option} {path} is a directory, expected a file path")
    if path.exists() and not path.is_file():
        raise UsageError(f"{option} {path}: not a regular file (refusing to replace it)")
    parent = path.parent if str(path.parent) else Path(".")
    if create:
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(
                f"{option} {path}: cannot create folder {parent} ({exc.strerror or exc})"
            ) from None
    existing = parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{option} {path}: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UsageError(f"{option} {path}: not writable")
    probe_writable(existing, f"{option} {path}", f".{path.name}.")
    return path


def probe_writable(folder: Path, what: str, prefix: str = ".colonverify-") -> None:
    """UsageError (``WHAT: not writable``) unless a file can be made in ``folder``: the only reliable test
    (read-only mounts, quotas, root)."""
    try:
        fd, probe = tempfile.mkstemp(prefix=prefix, suffix=".probe", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{what}: not writable ({exc.strerror or exc})") from None


def write_atomic(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, fsync'ed, then renamed;
    missing folders are created, and a ``path`` that is not a regular file is refused (UsageError)."""
    path = Path(path)
    if path.exists() and not path.is_file():  # a FIFO or a device: the rename would replace it
        raise UsageError(f"{path}: not a regular file (refusing to replace it)")
    parent = path.parent if str(path.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    IN_FLIGHT.add(tmp)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _file_mode(path))  # mkstemp's is 0600: give the file the mode a plain open() would
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    finally:
        IN_FLIGHT.discard(tmp)


def _file_mode(path: Path) -> int:
    """The mode ``path`` keeps if it exists, else the umask's default for a new file (0666 less umask)."""
    try:
        return path.stat().st_mode & 0o777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


IN_FLIGHT: set[str] = set()
"""Temporary files of writes in progress in this process (``remove_in_flight`` on a hard exit)."""


def remove_in_flight() -> None:
    """Delete the temporary files of interrupted writes: for a process about to ``os._exit``."""
    for tmp in list(IN_FLIGHT):
        with contextlib.suppress(OSError):
            os.unlink(tmp)
    IN_FLIGHT.clear()
