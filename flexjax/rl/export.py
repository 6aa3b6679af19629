"""Export trained policies to ``.npz`` and run them with numpy alone.

This module imports only numpy (and the standard library) at import time, so
a real-time controller can ``from flexjax.rl.export import NumpyPolicy`` without
JAX installed. :func:`export_policy` accepts JAX arrays but converts them with
``numpy.asarray``.

File layout (``np.load(path)`` keys, no pickles)::

    w0, b0, w1, b1, ...   layer weights [n_in, n_out] and biases [n_out]
    log_std               [A] (optional; Gaussian policies)
    obs_mean, obs_std     [O] normaliser; obs_clip [] (inf: no clipping)
    obs_size, action_size, num_layers   [] int
    activation            str: relu | tanh | swish | silu | elu
    action_transform      str: clip (TRPO: clip the mean to the action box)
                               | tanh (Brax PPO tanh-normal: tanh of the loc half)
                               | expected_clip (TRPO: E[clip(mean + std noise, -1, 1)],
                                 needs log_std; format_version 2)
    action_low, action_high   [A] action box (default -1, 1)
    meta_json             str: user metadata as JSON
    format_version        [] int

Checks: :func:`export_policy` refuses non-finite weights, biases, log-std or
normaliser values, an unknown activation or action transform, ``obs_std <= 0``
and ``action_low > action_high``; :class:`NumpyPolicy` checks the same when it
loads a file (and names the file), so a damaged or hand-edited policy is never
run.

Non-finite observations: by default ``policy(obs)`` raises
:class:`flexjax._util.errors.NonFiniteError` (a ``FloatingPointError``) when an
observation holds NaN or inf, so that a broken sensor stops the caller.
``NumpyPolicy(path, nonfinite_obs="safe_action")`` instead returns
``safe_action`` for each such row (default: the middle of the action box,
i.e. 0 for [-1, 1]; pass your own, within the box), for a real-time loop that
must always send a command; ``policy.nonfinite_count`` counts those rows.

The deterministic action is::

    x = clip((obs - obs_mean) / obs_std, -obs_clip, obs_clip)
    h = act(x @ w0 + b0) ... ; out = h @ w_last + b_last
    a = transform(out[..., :action_size])   # then clipped to [action_low, action_high]
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import zipfile

import numpy as np

from flexjax._util.errors import NonFiniteError

NONFINITE_OBS = ("raise", "safe_action")
FORMAT_VERSION = 2  # 2: action_transform expected_clip (files without it are still written as 1)
_ACTIVATIONS = {
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "swish": lambda x: x / (1.0 + np.exp(-x)),
    "silu": lambda x: x / (1.0 + np.exp(-x)),
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
}
_TRANSFORMS = ("clip", "tanh", "expected_clip")
_erf = np.vectorize(math.erf, otypes=[np.float64])


def expected_clip(mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """E[clip(mean + std * noise, -1, 1)], noise ~ N(0, 1), with numpy and math alone (the twin of
    :func:`flexjax.rl.agents.networks.expected_clip`)."""
    a, b = (-1.0 - mean) / std, (1.0 - mean) / std
    lo, hi = 0.5 * (1.0 + _erf(a / math.sqrt(2.0))), 0.5 * (1.0 + _erf(b / math.sqrt(2.0)))
    pdf = lambda z: np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)  # noqa: E731
    return mean * (hi - lo) + std * (pdf(a) - pdf(b)) - lo + (1.0 - hi)


def _layers_to_numpy(params: Any) -> tuple[list, np.ndarray | None]:
    layers = params["layers"] if isinstance(params, dict) else params
    log_std = params.get("log_std") if isinstance(params, dict) else None
    out = [(np.asarray(layer["w"], dtype=np.float64), np.asarray(layer["b"], dtype=np.float64)) for layer in layers]
    if not out:
        raise ValueError("policy_params: no layers")
    return out, (None if log_std is None else np.asarray(log_std, dtype=np.float64))


def export_policy(path: str | os.PathLike, policy_params: Any, normaliser: Any = None,
                  meta: dict | None = None) -> str:
    """Write a policy to ``path`` (``.npz``); returns the path written.

    policy_params: a :class:`flexjax.rl.agents.networks.PolicySnapshot` (then
    ``normaliser`` and the snapshot's static fields are taken from it), or
    ``{'layers': [{'w', 'b'}, ...], 'log_std': ...}``, or a bare layer list.
    normaliser: anything with ``.mean`` and ``.std`` (or a dict with those
    keys), or ``None`` for the identity.
    meta: ``activation`` (default relu), ``action_transform`` (clip), ``obs_clip``
    (inf), ``action_size`` (the last layer's width), ``action_low`` /
    ``action_high`` (-1 / 1); every other entry is stored as JSON metadata.
    """
    meta = dict(meta or {})
    if hasattr(policy_params, "params") and hasattr(policy_params, "normaliser"):
        snap = policy_params
        meta = {**snap.meta(), **meta}
        normaliser = snap.normaliser if normaliser is None else normaliser
        policy_params = snap.params
    layers, log_std = _layers_to_numpy(policy_params)
    for i, ((w, b), (w_next, _)) in enumerate(zip(layers[:-1], layers[1:])):
        if w.shape[1] != w_next.shape[0] or b.shape != (w.shape[1],):
            raise ValueError(f"policy_params: layer {i} shape {w.shape} / bias {b.shape} does not chain "
                             f"into layer {i + 1} of shape {w_next.shape}")
    obs_size = layers[0][0].shape[0]
    out_size = layers[-1][0].shape[1]
    activation = meta.pop("activation", "relu")
    transform = meta.pop("action_transform", "clip")
    obs_clip = float(meta.pop("obs_clip", math.inf))
    action_size = int(meta.pop("action_size", out_size))
    if activation not in _ACTIVATIONS:
        raise ValueError(f"activation: must be one of {tuple(_ACTIVATIONS)}, got {activation!r}")
    if transform not in _TRANSFORMS:
        raise ValueError(f"action_transform: must be one of {_TRANSFORMS}, got {transform!r}")
    if transform == "expected_clip" and log_std is None:
        raise ValueError("action_transform: 'expected_clip' needs the policy's log_std")
    if not 1 <= action_size <= out_size:
        raise ValueError(f"action_size: must be in [1, {out_size}] (the output width), got {action_size}")
    if not obs_clip > 0:
        raise ValueError(f"obs_clip: must be > 0 (inf for none), got {obs_clip}")
    low = np.broadcast_to(np.asarray(meta.pop("action_low", -1.0), np.float64), (action_size,)).copy()
    high = np.broadcast_to(np.asarray(meta.pop("action_high", 1.0), np.float64), (action_size,)).copy()
    if np.any(low > high):
        raise ValueError(f"action_low/action_high: need low <= high, got {low} / {high}")
    if normaliser is None:
        mean, std = np.zeros(obs_size), np.ones(obs_size)
    elif isinstance(normaliser, dict):
        mean, std = normaliser["mean"], normaliser["std"]
    else:
        mean, std = normaliser.mean, normaliser.std
    mean = np.asarray(mean, np.float64)
    std = np.asarray(std, np.float64)
    if mean.shape != (obs_size,) or std.shape != (obs_size,):
        raise ValueError(f"normaliser: mean/std must have shape ({obs_size},), got {mean.shape} / {std.shape}")
    for i, (w, b) in enumerate(layers):
        _require_finite(f"policy_params: layer {i} weights (w{i})", w)
        _require_finite(f"policy_params: layer {i} bias (b{i})", b)
    if log_std is not None:
        _require_finite("policy_params: log_std", log_std)
    _require_finite("normaliser: mean", mean)
    _require_finite("normaliser: std", std)
    _require_finite("action_low/action_high", np.concatenate([low, high]))
    if np.any(std <= 0):
        raise ValueError("normaliser: std must be > 0")
    arrays = {f"w{i}": w for i, (w, _) in enumerate(layers)}
    arrays.update({f"b{i}": b for i, (_, b) in enumerate(layers)})
    if log_std is not None:
        arrays["log_std"] = log_std
    arrays.update(
        obs_mean=mean, obs_std=std, obs_clip=np.asarray(obs_clip),
        obs_size=np.asarray(obs_size), action_size=np.asarray(action_size), num_layers=np.asarray(len(layers)),
        activation=np.asarray(activation), action_transform=np.asarray(transform),
        action_low=low, action_high=high, meta_json=np.asarray(json.dumps(_strict(meta), default=_jsonable, allow_nan=False)),
        format_version=np.asarray(2 if transform == "expected_clip" else 1),  # older readers refuse only what they would misread
    )
    from flexjax._util import io

    path = os.fspath(path)
    io.atomic_write(path, lambda f: np.savez(f, **arrays))  # ordinary permissions, fsynced
    return path


def _require_finite(name: str, x) -> None:
    x = np.asarray(x)
    if not np.all(np.isfinite(x)):
        bad = int(np.size(x) - np.count_nonzero(np.isfinite(x)))
        raise ValueError(f"{name}: {bad} of {np.size(x)} values are NaN or inf")


def _strict(meta):
    from flexjax._util import io

    return io.jsonable(meta)


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, tuple):
        return list(x)
    return str(x)


class NumpyPolicy:
    """A deterministic policy loaded from an :func:`export_policy` file, numpy only.

    ``policy(obs)`` takes [obs_size] or [B, obs_size] and returns the action
    [action_size] or [B, action_size] (float64).

    ``nonfinite_obs``: ``"raise"`` (default; :class:`~flexjax._util.errors.NonFiniteError`
    for an observation with NaN / inf) or ``"safe_action"`` (return ``safe_action`` for
    such rows; default the middle of the action box). See the module docstring.
    """

    def __init__(self, path: str | os.PathLike, nonfinite_obs: str = "raise", safe_action=None):
        if nonfinite_obs not in NONFINITE_OBS:
            raise ValueError(f"nonfinite_obs: must be one of {NONFINITE_OBS}, got {nonfinite_obs!r}")
        path = os.fspath(path)
        try:
            self._load(path)
        except (zipfile.BadZipFile, EOFError) as exc:
            raise ValueError(f"{path}: not a readable policy .npz ({exc})") from exc
        except KeyError as exc:
            raise ValueError(f"{path}: not a flexjax policy file (missing {exc})") from exc
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: meta_json is not valid JSON ({exc})") from exc
        self._validate(path)
        self._act = _ACTIVATIONS[self.activation]
        self.nonfinite_obs = nonfinite_obs
        self.nonfinite_count = 0
        mid = 0.5 * (self.action_low + self.action_high)
        safe = mid if safe_action is None else np.broadcast_to(np.asarray(safe_action, np.float64),
                                                                (self.action_size,)).copy()
        if not np.all(np.isfinite(safe)) or np.any(safe < self.action_low) or np.any(safe > self.action_high):
            raise ValueError(f"safe_action: must be finite and within [action_low, action_high], got {safe}")
        self.safe_action = safe

    def _load(self, path: str) -> None:
        with np.load(path, allow_pickle=False) as data:
            version = int(data["format_version"])
            if version > FORMAT_VERSION:
                raise ValueError(f"{path}: format_version {version} is newer than supported {FORMAT_VERSION}")
            n = int(data["num_layers"])
            self.layers = [(data[f"w{i}"].astype(np.float64), data[f"b{i}"].astype(np.float64)) for i in range(n)]
            self.log_std = data["log_std"].astype(np.float64) if "log_std" in data.files else None
            self.obs_mean = data["obs_mean"].astype(np.float64)
            self.obs_std = data["obs_std"].astype(np.float64)
            self.obs_clip = float(data["obs_clip"])
            self.obs_size = int(data["obs_size"])
            self.action_size = int(data["action_size"])
            self.activation = str(data["activation"])
            self.action_transform = str(data["action_transform"])
            self.action_low = data["action_low"].astype(np.float64)
            self.action_high = data["action_high"].astype(np.float64)
            self.meta = json.loads(str(data["meta_json"]))

    def _validate(self, path: str) -> None:
        def fail(msg):
            raise ValueError(f"{path}: {msg}")

        if self.activation not in _ACTIVATIONS:
            fail(f"activation {self.activation!r} is not one of {tuple(_ACTIVATIONS)}")
        if self.action_transform not in _TRANSFORMS:
            fail(f"action_transform {self.action_transform!r} is not one of {_TRANSFORMS}")
        if self.action_transform == "expected_clip" and self.log_std is None:
            fail("action_transform 'expected_clip' needs log_std, which the file lacks")
        if not self.layers:
            fail("no layers (num_layers 0)")
        try:
            for i, (w, b) in enumerate(self.layers):
                _require_finite(f"layer {i} weights (w{i})", w)
                _require_finite(f"layer {i} bias (b{i})", b)
            for name in ("log_std", "obs_mean", "obs_std", "action_low", "action_high"):
                if getattr(self, name) is not None:
                    _require_finite(name, getattr(self, name))
        except ValueError as exc:
            fail(str(exc))
        if not self.obs_clip > 0:
            fail(f"obs_clip must be > 0 (inf for none), got {self.obs_clip}")
        w0 = self.layers[0][0]
        if w0.ndim != 2 or w0.shape[0] != self.obs_size:
            fail(f"w0 has shape {w0.shape}, expected ({self.obs_size}, n)")
        for i, (w, b) in enumerate(self.layers):
            if w.ndim != 2 or b.shape != (w.shape[1],) or (i and w.shape[0] != self.layers[i - 1][0].shape[1]):
                fail(f"layer {i} weights {w.shape} / bias {b.shape} do not chain")
        if not 1 <= self.action_size <= self.layers[-1][0].shape[1]:
            fail(f"action_size {self.action_size} exceeds the output width {self.layers[-1][0].shape[1]}")
        for name in ("obs_mean", "obs_std"):
            if getattr(self, name).shape != (self.obs_size,):
                fail(f"{name} has shape {getattr(self, name).shape}, expected ({self.obs_size},)")
        if np.any(self.obs_std <= 0):
            fail(f"obs_std must be > 0, got {self.obs_std}")
        for name in ("action_low", "action_high"):
            if getattr(self, name).shape != (self.action_size,):
                fail(f"{name} has shape {getattr(self, name).shape}, expected ({self.action_size},)")
        if np.any(self.action_low > self.action_high):
            fail(f"action_low must be <= action_high, got {self.action_low} / {self.action_high}")
        if self.log_std is not None and self.log_std.shape != (self.action_size,):
            fail(f"log_std has shape {self.log_std.shape}, expected ({self.action_size},)")

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float64)
        if x.ndim not in (1, 2) or x.shape[-1] != self.obs_size:
            raise ValueError(f"obs: expected shape [{self.obs_size}] or [B, {self.obs_size}], got {x.shape}")
        bad = ~np.all(np.isfinite(x), axis=-1)
        if np.any(bad):
            if self.nonfinite_obs == "raise":
                idx = np.argwhere(~np.isfinite(x))[0].tolist()
                raise NonFiniteError(f"obs: non-finite value {x[tuple(idx)]} at index {idx} (NumpyPolicy("
                                     "nonfinite_obs='safe_action') returns a safe action instead)", what="obs")
            self.nonfinite_count += int(np.sum(bad))
            x = np.where(bad[..., None], self.obs_mean, x)
        x = (x - self.obs_mean) / self.obs_std
        if math.isfinite(self.obs_clip):
            x = np.clip(x, -self.obs_clip, self.obs_clip)
        for i, (w, b) in enumerate(self.layers):
            x = x @ w + b
            if i < len(self.layers) - 1:
                x = self._act(x)
        x = x[..., : self.action_size]
        if self.action_transform == "tanh":
            x = np.tanh(x)
        elif self.action_transform == "expected_clip":
            x = expected_clip(x, np.exp(self.log_std))
        out = np.clip(x, self.action_low, self.action_high)
        if np.any(bad):
            out = np.where(bad[..., None], self.safe_action, out)
        return out
