"""Atomic, verified save / load of training state.

Format (simple and dependency-free; orbax is not needed): one directory per
checkpoint, ``<root>/ckpt_<step:010d>/`` holding

- ``state.npz``: the leaves of the state pytree, in ``tree_flatten`` order,
  under keys ``leaf_00000, ...``; ``paths.json`` names each leaf by its key
  path so that a structure mismatch is reported clearly;
- ``meta.json``: user metadata (config, step counters, ...), strict JSON;
- ``manifest.json``: size and sha256 of each of the three files above.

Writing: the files go into a temporary sibling directory ``.tmp_ckpt_*``, each
fsynced, then the manifest; the directory is fsynced, moved into place with
``os.replace`` and the parent fsynced. A crash mid-write leaves at most a
``.tmp_ckpt_*`` folder, which :func:`remove_orphans` (called by every save and
at the start of a training run) deletes. Files and folders get the ordinary
permissions (0666 / 0777 less the umask).

Reading: :func:`verify_checkpoint` checks the manifest (sizes, checksums) and
that the JSON files parse; :func:`latest_checkpoint` returns the newest *intact*
checkpoint, warning (:class:`CheckpointWarning`) about each damaged newer one it
skips, and raises :class:`~flexjax._util.errors.CheckpointError` naming the
folder when checkpoints exist but none is intact. Checkpoints written before
manifests existed are verified by reading them (zip CRCs, JSON).

Loading needs a *template* pytree of the same structure (e.g. a freshly
initialised training state): the tree structure is code, only array values are
stored. PRNG keys must be raw ``uint32`` key arrays (``jax.random.PRNGKey``),
not typed keys.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import warnings
import zipfile
from typing import Any

import jax
import numpy as np

from flexjax._util import io
from flexjax._util.errors import CheckpointError

__all__ = ["CheckpointError", "CheckpointWarning", "save_checkpoint", "load_checkpoint", "latest_checkpoint",
           "list_checkpoints", "verify_checkpoint", "read_metadata", "read_leaves", "restore_latest",
           "remove_orphans"]

_NAME = re.compile(r"^ckpt_(\d{10})$")
_TEMP_PREFIXES = (".tmp_ckpt_", ".old_ckpt_")
FILES = ("state.npz", "paths.json", "meta.json")
MANIFEST = "manifest.json"


class CheckpointWarning(UserWarning):
    """A damaged checkpoint was skipped."""


def _paths(tree: Any) -> list[str]:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [jax.tree_util.keystr(p) for p, _ in flat]


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_file(path: str, write) -> None:
    with open(path, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.chmod(path, io.file_mode())


def _entries(directory: str | os.PathLike) -> list[tuple[str, str]]:
    """``(name, path)`` of everything in ``directory`` (none when it is not a folder)."""
    root = os.fspath(directory)
    return [(n, os.path.join(root, n)) for n in os.listdir(root)] if os.path.isdir(root) else []


def remove_orphans(directory: str | os.PathLike) -> list[str]:
    """Delete the temp folders a killed checkpoint write left in ``directory``; returns their paths."""
    gone = [path for name, path in _entries(directory) if name.startswith(_TEMP_PREFIXES)]
    for path in gone:
        shutil.rmtree(path, ignore_errors=True)
    return gone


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
    meta_text = io.dumps_json({"step": int(step), **(metadata or {})}, indent=1, default=_json_default)
    paths_text = json.dumps(_paths(tree))
    remove_orphans(root)
    final = os.path.join(root, f"ckpt_{int(step):010d}")
    tmp = tempfile.mkdtemp(prefix=".tmp_ckpt_", dir=root)
    try:
        os.chmod(tmp, io.dir_mode())
        _write_file(os.path.join(tmp, "state.npz"),
                    lambda f: np.savez(f, **{f"leaf_{i:05d}": x for i, x in enumerate(leaves)}))
        _write_file(os.path.join(tmp, "paths.json"), lambda f: f.write(paths_text.encode()))
        _write_file(os.path.join(tmp, "meta.json"), lambda f: f.write(meta_text.encode()))
        manifest = {"format": 1, "files": {
            name: {"size": os.path.getsize(os.path.join(tmp, name)), "sha256": _sha256(os.path.join(tmp, name))}
            for name in FILES}}
        _write_file(os.path.join(tmp, MANIFEST), lambda f: f.write(json.dumps(manifest, indent=1).encode()))
        io.fsync_dir(tmp)
        if os.path.exists(final):
            old = tempfile.mkdtemp(prefix=".old_ckpt_", dir=root)
            os.replace(final, os.path.join(old, "x"))
            shutil.rmtree(old, ignore_errors=True)
        os.replace(tmp, final)
        io.fsync_dir(root)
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
    """Checkpoint folders under ``directory`` (with a ``meta.json``), oldest first; not verified."""
    found = [(int(m.group(1)), path) for name, path in _entries(directory)
             if (m := _NAME.match(name)) and os.path.isfile(os.path.join(path, "meta.json"))]
    return [p for _, p in sorted(found)]


def _load_json(path: str, what: str):
    try:
        with open(path, "rb") as f:
            return json.loads(f.read().decode("utf-8"))
    except FileNotFoundError as exc:
        raise CheckpointError(f"{what}: {path} is missing") from exc
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{what}: {path} is not valid JSON ({exc})") from exc


def verify_checkpoint(path: str | os.PathLike) -> None:
    """Raise :class:`~flexjax._util.errors.CheckpointError` (naming the file) unless the checkpoint
    at ``path`` is intact: every file of its manifest present with the recorded size and sha256,
    the JSON files valid. Without a manifest (older checkpoints): every zip member's CRC and the
    JSON files are checked instead."""
    path = os.fspath(path)
    if not os.path.isdir(path):
        raise CheckpointError(f"checkpoint: {path} is not a folder")
    manifest_path = os.path.join(path, MANIFEST)
    if os.path.isfile(manifest_path):
        manifest = _load_json(manifest_path, "checkpoint")
        files = manifest.get("files") if isinstance(manifest, dict) else None
        if not isinstance(files, dict) or set(files) != set(FILES):
            raise CheckpointError(f"checkpoint: {manifest_path} does not list {', '.join(FILES)}")
        for name, rec in files.items():
            f = os.path.join(path, name)
            if not os.path.isfile(f):
                raise CheckpointError(f"checkpoint: {f} is missing")
            size = os.path.getsize(f)
            if size != rec.get("size"):
                raise CheckpointError(f"checkpoint: {f} has {size} bytes, the manifest says {rec.get('size')} "
                                      "(truncated or replaced)")
            if _sha256(f) != rec.get("sha256"):
                raise CheckpointError(f"checkpoint: {f} does not match its sha256 in the manifest (damaged)")
    else:
        npz = os.path.join(path, "state.npz")
        if not os.path.isfile(npz):
            raise CheckpointError(f"checkpoint: {npz} is missing")
        try:
            with zipfile.ZipFile(npz) as z:
                bad = z.testzip()
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            raise CheckpointError(f"checkpoint: {npz} is not a readable npz ({exc})") from exc
        if bad is not None:
            raise CheckpointError(f"checkpoint: {npz} member {bad} fails its CRC check (damaged)")
    for name in ("paths.json", "meta.json"):
        _load_json(os.path.join(path, name), "checkpoint")


def latest_checkpoint(directory: str | os.PathLike, verify: bool = True) -> str | None:
    """Path of the newest intact checkpoint under ``directory``, or ``None`` when there is none.

    Damaged newer ones are skipped with a :class:`CheckpointWarning` naming each; when
    checkpoints exist and none is intact, :class:`~flexjax._util.errors.CheckpointError` names
    the folder and what is wrong with each. ``verify=False``: the newest, unchecked."""
    ckpts = list_checkpoints(directory)
    if not verify:
        return ckpts[-1] if ckpts else None
    problems = []
    for path in reversed(ckpts):
        try:
            verify_checkpoint(path)
        except CheckpointError as exc:
            problems.append(str(exc))
            reason = str(exc).removeprefix("checkpoint: ")
            warnings.warn(f"skipping damaged checkpoint {path}: {reason}", CheckpointWarning, stacklevel=2)
            continue
        return path
    if problems:
        raise CheckpointError(f"checkpoint: no intact checkpoint in {os.fspath(directory)} "
                              f"({len(problems)} damaged: {'; '.join(problems)})")
    return None


def read_metadata(path: str | os.PathLike) -> dict:
    """The ``meta.json`` of a checkpoint (cheap; loads no arrays; not verified)."""
    meta = _load_json(os.path.join(os.fspath(path), "meta.json"), "checkpoint")
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint: {os.path.join(os.fspath(path), 'meta.json')} is not a JSON object")
    return meta


def read_leaves(path: str | os.PathLike) -> tuple[list[str], list[np.ndarray], dict]:
    """``(key paths, leaves, metadata)`` of a verified checkpoint, without a template."""
    path = os.fspath(path)
    verify_checkpoint(path)
    meta = read_metadata(path)
    saved_paths = _load_json(os.path.join(path, "paths.json"), "checkpoint")
    npz = os.path.join(path, "state.npz")
    try:
        with np.load(npz, allow_pickle=False) as data:
            leaves = [data[f"leaf_{i:05d}"] for i in range(len(saved_paths))]
    except (zipfile.BadZipFile, KeyError, OSError, EOFError, ValueError) as exc:
        raise CheckpointError(f"checkpoint: {npz} cannot be read ({exc})") from exc
    return saved_paths, leaves, meta


def load_checkpoint(path: str | os.PathLike, template: Any) -> tuple[Any, dict]:
    """Load ``(tree, metadata)``; ``tree`` gets ``template``'s structure and dtypes.

    The checkpoint is verified first (:func:`verify_checkpoint`)."""
    path = os.fspath(path)
    saved_paths, leaves, meta = read_leaves(path)
    tmpl_leaves, treedef = jax.tree_util.tree_flatten(template)
    tmpl_paths = _paths(template)
    if saved_paths != tmpl_paths:
        missing = sorted(set(tmpl_paths) - set(saved_paths))[:5]
        extra = sorted(set(saved_paths) - set(tmpl_paths))[:5]
        raise CheckpointError(
            f"checkpoint {path}: tree structure differs from the template "
            f"(missing {missing}, unexpected {extra})"
        )
    out = []
    for p, t, x in zip(tmpl_paths, tmpl_leaves, leaves):
        t = np.asarray(t) if not hasattr(t, "shape") else t
        if tuple(x.shape) != tuple(t.shape):
            raise CheckpointError(f"checkpoint {path}: leaf {p} has shape {x.shape}, template {t.shape}")
        out.append(jax.numpy.asarray(x, dtype=t.dtype))
    return jax.tree_util.tree_unflatten(treedef, out), meta


def restore_latest(directory: str | os.PathLike, template: Any) -> tuple[Any, dict] | None:
    """:func:`load_checkpoint` of the newest intact checkpoint, or ``None`` if there is none."""
    path = latest_checkpoint(directory)
    return None if path is None else load_checkpoint(path, template)
