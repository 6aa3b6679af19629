"""Atomic save / load of training state.

Format (simple and dependency-free; orbax is not needed): one directory per
checkpoint, ``<root>/ckpt_<step:010d>/`` holding

- ``state.npz``: the leaves of the state pytree, in ``tree_flatten`` order,
  under keys ``leaf_00000, ...``; ``paths.json`` names each leaf by its key
  path so that a structure mismatch is reported clearly;
- ``meta.json``: user metadata (config, step counters, ...).

A checkpoint is written into a temporary sibling directory and moved into place
with ``os.replace``, so a crash mid-write never leaves a partial checkpoint
that :func:`latest_checkpoint` would pick up. Loading needs a *template*
pytree of the same structure (e.g. a freshly initialised training state): the
tree structure is code, only array values are stored. PRNG keys must be raw
``uint32`` key arrays (``jax.random.PRNGKey``), not typed keys.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from typing import Any

import jax
import numpy as np

_NAME = re.compile(r"^ckpt_(\d{10})$")


def _paths(tree: Any) -> list[str]:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [jax.tree_util.keystr(p) for p, _ in flat]


def save_checkpoint(directory: str | os.PathLike, step: int, tree: Any, metadata: dict | None = None,
                    keep: int | None = 3) -> str:
    """Write ``tree`` (pytree of arrays) and ``metadata`` (JSON-able) as step ``step``.

    Returns the checkpoint path. Keeps only the newest ``keep`` checkpoints
    (``None`` keeps all). Overwrites an existing checkpoint of the same step.
    """
    if isinstance(step, bool) or int(step) != step or step < 0:
        raise ValueError(f"step: must be an integer >= 0, got {step!r}")
    if keep is not None and (int(keep) != keep or keep < 1):
        raise ValueError(f"keep: must be None or an integer >= 1, got {keep!r}")
    root = os.fspath(directory)
    os.makedirs(root, exist_ok=True)
    leaves = [np.asarray(x) for x in jax.device_get(jax.tree_util.tree_leaves(tree))]
    for p, x in zip(_paths(tree), leaves):
        if x.dtype == object:
            raise ValueError(f"tree{p}: leaf is not a numeric array (dtype object)")
    final = os.path.join(root, f"ckpt_{int(step):010d}")
    tmp = tempfile.mkdtemp(prefix=".tmp_ckpt_", dir=root)
    try:
        with open(os.path.join(tmp, "state.npz"), "wb") as f:
            np.savez(f, **{f"leaf_{i:05d}": x for i, x in enumerate(leaves)})
        with open(os.path.join(tmp, "paths.json"), "w") as f:
            json.dump(_paths(tree), f)
        with open(os.path.join(tmp, "meta.json"), "w") as f:
            json.dump({"step": int(step), **(metadata or {})}, f, indent=1, default=_json_default)
            f.flush()
            os.fsync(f.fileno())
        if os.path.exists(final):
            old = tempfile.mkdtemp(prefix=".old_ckpt_", dir=root)
            os.replace(final, os.path.join(old, "x"))
            shutil.rmtree(old, ignore_errors=True)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if keep is not None:
        for path in list_checkpoints(root)[:-keep]:
            shutil.rmtree(path, ignore_errors=True)
    return final


def _json_default(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.ndarray,)):
        return x.tolist()
    if isinstance(x, tuple):
        return list(x)
    raise TypeError(f"metadata: value {x!r} of type {type(x).__name__} is not JSON serialisable")


def list_checkpoints(directory: str | os.PathLike) -> list[str]:
    """Complete checkpoints under ``directory``, oldest first."""
    root = os.fspath(directory)
    if not os.path.isdir(root):
        return []
    found = []
    for name in os.listdir(root):
        m = _NAME.match(name)
        if m and os.path.isfile(os.path.join(root, name, "meta.json")):
            found.append((int(m.group(1)), os.path.join(root, name)))
    return [p for _, p in sorted(found)]


def latest_checkpoint(directory: str | os.PathLike) -> str | None:
    """Path of the newest complete checkpoint, or ``None``."""
    ckpts = list_checkpoints(directory)
    return ckpts[-1] if ckpts else None


def read_metadata(path: str | os.PathLike) -> dict:
    """The ``meta.json`` of a checkpoint (cheap; loads no arrays)."""
    with open(os.path.join(os.fspath(path), "meta.json")) as f:
        return json.load(f)


def load_checkpoint(path: str | os.PathLike, template: Any) -> tuple[Any, dict]:
    """Load ``(tree, metadata)``; ``tree`` gets ``template``'s structure and dtypes."""
    path = os.fspath(path)
    meta = read_metadata(path)
    with open(os.path.join(path, "paths.json")) as f:
        saved_paths = json.load(f)
    tmpl_leaves, treedef = jax.tree_util.tree_flatten(template)
    tmpl_paths = _paths(template)
    if saved_paths != tmpl_paths:
        missing = sorted(set(tmpl_paths) - set(saved_paths))[:5]
        extra = sorted(set(saved_paths) - set(tmpl_paths))[:5]
        raise ValueError(
            f"checkpoint {path}: tree structure differs from the template "
            f"(missing {missing}, unexpected {extra})"
        )
    with np.load(os.path.join(path, "state.npz"), allow_pickle=False) as data:
        leaves = [data[f"leaf_{i:05d}"] for i in range(len(tmpl_leaves))]
    out = []
    for p, t, x in zip(tmpl_paths, tmpl_leaves, leaves):
        t = np.asarray(t) if not hasattr(t, "shape") else t
        if tuple(x.shape) != tuple(t.shape):
            raise ValueError(f"checkpoint {path}: leaf {p} has shape {x.shape}, template {t.shape}")
        out.append(jax.numpy.asarray(x, dtype=t.dtype))
    return jax.tree_util.tree_unflatten(treedef, out), meta


def restore_latest(directory: str | os.PathLike, template: Any) -> tuple[Any, dict] | None:
    """:func:`load_checkpoint` of the newest checkpoint, or ``None`` if there is none."""
    path = latest_checkpoint(directory)
    return None if path is None else load_checkpoint(path, template)
