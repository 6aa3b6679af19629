"""Atomic file output: results are written to a temp file and renamed, so an
interrupted run never leaves a half-written file in place of a good one."""

from __future__ import annotations

import json
import os
import pathlib
import tempfile
from typing import Any

import numpy as np


def atomic_write(path: pathlib.Path, write) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _jsonable(x: Any):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def write_json(path, obj) -> pathlib.Path:
    """Write ``obj`` (numpy arrays allowed) as indented JSON, atomically."""
    text = json.dumps(_jsonable(obj), indent=2, sort_keys=True)
    return atomic_write(path, lambda f: f.write(text.encode()))


def write_text(path, text: str) -> pathlib.Path:
    return atomic_write(path, lambda f: f.write(text.encode()))


def write_npz(path, **arrays) -> pathlib.Path:
    return atomic_write(path, lambda f: np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()}))


def save_figure(fig, path) -> pathlib.Path:
    """Save a matplotlib figure atomically (format from the suffix)."""
    path = pathlib.Path(path)
    return atomic_write(path, lambda f: fig.savefig(f, format=path.suffix.lstrip(".") or "png", dpi=120, bbox_inches="tight"))
