"""Atomic file output: results are written to a temp file and renamed, so an
interrupted run never leaves a half-written file in place of a good one.

Files get the ordinary permissions of a new file (0666 less the umask, usually
0644), not the 0600 of the temp file; the data and the folder entry are fsynced
before and after the rename. JSON is strict: non-finite floats are written as
``null`` (never the ``NaN`` / ``Infinity`` tokens strict readers reject).

:func:`check_output_dir` / :func:`check_output_file` are what the commands call
before any compile: the folder must be writable, and results already there are
kept unless ``overwrite`` is given.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import tempfile
from typing import Any, Iterable

import numpy as np

from flexjax._util.errors import OutputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """Permissions of a new file: 0666 less the umask (0644 with the usual 022)."""
    return 0o666 & ~_umask()


def dir_mode() -> int:
    """Permissions of a new folder: 0777 less the umask (0755 with the usual 022)."""
    return 0o777 & ~_umask()


def fsync_dir(path) -> None:
    """fsync a folder, so that a rename inside it survives a power cut (no-op where unsupported)."""
    try:
        fd = os.open(os.fspath(path), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: pathlib.Path, write) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)
    return path


def jsonable(x: Any):
    """``x`` with numpy values made plain and non-finite floats made ``None``."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if hasattr(x, "tolist"):  # numpy arrays and scalars: tolist() may give floats, NaN among them
        return jsonable(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


_jsonable = jsonable


def dumps_json(obj, **kw) -> str:
    """Strict JSON text of ``obj`` (:func:`jsonable`; ``allow_nan=False``)."""
    return json.dumps(jsonable(obj), allow_nan=False, **kw)


def write_json(path, obj) -> pathlib.Path:
    """Write ``obj`` (numpy arrays allowed) as indented strict JSON, atomically."""
    text = dumps_json(obj, indent=2, sort_keys=True)
    return atomic_write(path, lambda f: f.write(text.encode()))


def write_text(path, text: str) -> pathlib.Path:
    return atomic_write(path, lambda f: f.write(text.encode()))


def write_npz(path, **arrays) -> pathlib.Path:
    return atomic_write(path, lambda f: np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()}))


def save_figure(fig, path) -> pathlib.Path:
    """Save a matplotlib figure atomically (format from the suffix)."""
    path = pathlib.Path(path)
    return atomic_write(path, lambda f: fig.savefig(f, format=path.suffix.lstrip(".") or "png", dpi=120, bbox_inches="tight"))


def check_writable_dir(folder, flag: str = "--out") -> pathlib.Path:
    """Create ``folder`` (and parents) and prove it writable by creating and removing a file.

    Raises :class:`~flexjax._util.errors.OutputError` naming ``flag`` and the folder."""
    folder = pathlib.Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{flag}: {folder} exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".write_probe_")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{flag}: cannot write to {folder} ({exc.strerror or exc})") from exc
    return folder


def check_output_dir(folder, results: Iterable[str], overwrite: bool = False, flag: str = "--out") -> pathlib.Path:
    """:func:`check_writable_dir`, then refuse when ``folder`` already holds any of ``results``
    (file or folder names) unless ``overwrite``."""
    folder = check_writable_dir(folder, flag)
    if not overwrite:
        present = [n for n in results if (folder / n).exists()]
        if present:
            raise OutputError(f"{flag}: {folder} already holds {', '.join(present)}; pass --overwrite to replace "
                              "them or choose another folder")
    return folder


def check_output_file(path, overwrite: bool = False, flag: str = "--out") -> pathlib.Path:
    """The folder of ``path`` writable, and ``path`` not already there unless ``overwrite``."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise OutputError(f"{flag}: {path} is a folder, expected a file name")
    check_writable_dir(path.parent if str(path.parent) else pathlib.Path("."), flag)
    if path.exists() and not overwrite:
        raise OutputError(f"{flag}: {path} already exists; pass --overwrite to replace it or choose another name")
    return path
