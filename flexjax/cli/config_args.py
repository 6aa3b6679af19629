"""One configuration mechanism for every command: flags derived from config dataclasses, a JSON
settings file and dotted ``KEY=VALUE`` overrides.

A field ``segments: int = 5`` with ``metadata={"help": ..., "choices": ...}`` becomes
``--segments N``; a bool becomes ``--name`` / ``--no-name`` (``negatable=False``: ``--name`` only);
a tuple becomes ``--name V [V ...]`` (``nargs``) or one comma-separated value (``parse``). Other
metadata: ``flag`` (another flag name), ``metavar``, ``default_text`` (the help's default). A field
holding a dataclass contributes its own fields' flags (flat: ``--segments``, not ``--arm-segments``).
Every flag defaults to None, so only the flags actually given override a config.

A command's settings resolve as: the config's defaults < ``--config FILE.json`` < the flags given
< each ``--set KEY=VALUE`` in order (:func:`resolve_config`). Keys are field names, dotted into
nested configs (``arm.segments``) or nested JSON objects; a key of a nested config may also be
given flat (``segments``), as its flag is. Every error names the key and the keys allowed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import types
import typing
from typing import Any, Callable, Iterable, Mapping

from flexjax._util import validate

__all__ = ["add_config_flags", "config_from_args", "apply_overrides", "apply_mapping", "read_config_file",
           "add_override_flags", "resolve_config", "resolve_args", "optional_view", "given_fields"]


def _flag(name: str, prefix: str) -> str:
    return "--" + (prefix + name).replace("_", "-")


def _unwrap(kind):
    """``X`` of ``X | None``; anything else as it is."""
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if typing.get_origin(kind) in (typing.Union, types.UnionType) and len(args) == 1:
        return args[0]
    return kind


def _is_config(kind) -> bool:
    return isinstance(kind, type) and dataclasses.is_dataclass(kind)


def _tuple_item(kind):
    """The item type of ``tuple[T, ...]`` (None when ``kind`` is no such tuple)."""
    if typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        return args[0] if args else str
    return None


def add_config_flags(parser: argparse.ArgumentParser, cls, prefix: str = "", skip: Iterable[str] = ()) -> None:
    """Add one flag per field of dataclass ``cls`` that has a ``help`` (dest = ``prefix + field``),
    all defaulting to None; fields holding a dataclass add that dataclass's flags."""
    skip = set(skip)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        kind = _unwrap(hints[f.name])
        if _is_config(kind):
            add_config_flags(parser, kind, prefix, skip)
            continue
        if "help" not in f.metadata:
            continue
        meta = f.metadata
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        shown = meta.get("default_text", default)
        if isinstance(shown, tuple):
            shown = ("," if "parse" in meta else " ").join(map(str, shown))
        if kind is bool and not meta.get("negatable", True) and default is False:
            shown = None  # an on-switch: off unless given
        help_text = meta["help"] if shown is None or "(default" in meta["help"] else f"{meta['help']} (default {shown})"
        flag, dest = meta.get("flag") or _flag(f.name, prefix), prefix + f.name
        extra = {k: meta[k] for k in ("metavar",) if k in meta}
        if kind is bool:
            if meta.get("negatable", True):
                parser.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, default=None,
                                    help=help_text)
            else:
                parser.add_argument(flag, dest=dest, action="store_const", const=True, default=None,
                                    help=help_text)
            continue
        item = _tuple_item(kind)
        if "parse" in meta:
            parser.add_argument(flag, dest=dest, type=_named(meta["parse"], flag), default=None, help=help_text,
                                **extra)
        elif item is not None:
            parser.add_argument(flag, dest=dest, type=item, nargs=meta.get("nargs", "+"), default=None,
                                choices=meta.get("choices"), help=help_text, **extra)
        else:
            parser.add_argument(flag, dest=dest, type=kind, default=None, choices=meta.get("choices"),
                                help=help_text, **extra)


def _named(parse: Callable[[str], Any], flag: str) -> Callable[[str], Any]:
    def read(text: str):
        try:
            return parse(text)
        except ValueError as exc:  # argparse would hide the reason behind "invalid value"
            raise argparse.ArgumentTypeError(str(exc)) from None

    read.__name__ = flag
    return read


def config_from_args(cls, args: argparse.Namespace, base=None, prefix: str = ""):
    """``base`` (default ``cls()``) with the fields whose flags were given replaced (nested configs too)."""
    base = base if base is not None else cls()
    hints = typing.get_type_hints(cls)
    given = {}
    for f in dataclasses.fields(cls):
        kind = _unwrap(hints[f.name])
        if _is_config(kind):
            inner = getattr(base, f.name)
            new = config_from_args(kind, args, inner if inner is not None else kind(), prefix)
            if new != inner:
                given[f.name] = new
            continue
        value = getattr(args, prefix + f.name, None)
        if value is not None:
            given[f.name] = tuple(value) if isinstance(value, list) else value
    return dataclasses.replace(base, **given) if given else base


def resolve_args(args: argparse.Namespace, config, prefix: str = "") -> argparse.Namespace:
    """``args`` with every field of ``config`` (nested ones flat, as their flags are) set to its
    resolved value, and ``args.settings = config``: a command reads its settings as before."""
    out = argparse.Namespace(**vars(args))
    _write_back(out, config, prefix)
    out.settings = config
    return out


def _write_back(ns, config, prefix: str) -> None:
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            _write_back(ns, value, prefix)
        else:
            setattr(ns, prefix + f.name, value)


# ---------------------------------------------------------------- --set, --config


def _parse(key: str, text: str, kind) -> Any:
    if text.lower() in ("none", "null") and type(None) in typing.get_args(kind):
        return None
    kind = _unwrap(kind)
    try:
        if kind is bool:
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(f"expected true or false, got {text!r}")
        if kind in (int, float, str):
            return kind(text)
        item = _tuple_item(kind)
        if item is not None:
            try:
                value = json.loads(text)
            except json.JSONDecodeError:
                value = [x.strip() for x in text.split(",") if x.strip()]
            values = value if isinstance(value, list) else [value]
            return tuple(item(v) if item in (int, float, str) and isinstance(v, str) else v for v in values)
        return json.loads(text)
    except (ValueError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{key}: cannot read {text!r} as {getattr(kind, '__name__', kind)} ({exc})") from None


def _coerce(key: str, value: Any, kind) -> Any:
    """A JSON value for a field of type ``kind``: lists become tuples, integers floats where wanted."""
    kind = _unwrap(kind)
    if value is None:
        return None
    if _tuple_item(kind) is not None:
        return tuple(value) if isinstance(value, (list, tuple)) else (value,)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind in (int, float, str, bool) and not isinstance(value, kind):
        raise ValueError(f"{key}: expected {kind.__name__}, got {value!r}")
    return value


def _names(obj) -> dict[str, str]:
    """Accepted key -> field name: each field, ``-`` for ``_``, and a field's own ``flag``."""
    out = {}
    for f in dataclasses.fields(obj):
        out[f.name] = f.name
        out[f.name.replace("_", "-")] = f.name
        flag = f.metadata.get("flag")
        if flag:
            out[flag.lstrip("-")] = f.name
            out[flag.lstrip("-").replace("-", "_")] = f.name
    return out


def _route(obj, name: str, key: str) -> list[str]:
    """The field path of key part ``name`` in ``obj``: its own field, or the one nested config's
    field of that name (flat keys as the flags are flat)."""
    names = _names(obj)
    if name in names:
        return [names[name]]
    for f in dataclasses.fields(obj):
        inner = getattr(obj, f.name)
        if dataclasses.is_dataclass(inner) and name in _names(inner):
            return [f.name, _names(inner)[name]]
    known = sorted({f.name for f in dataclasses.fields(obj)} | {
        f"{f.name}.{g.name}" for f in dataclasses.fields(obj) if dataclasses.is_dataclass(getattr(obj, f.name))
        for g in dataclasses.fields(getattr(obj, f.name))})
    raise ValueError(f"{key}: unknown setting (known: {', '.join(known)})")


def _set(obj, path: list[str], key: str, value: Any, from_text: bool):
    if not dataclasses.is_dataclass(obj):
        raise ValueError(f"{key}: {type(obj).__name__} has no fields to set")
    route = _route(obj, path[0], key)
    name, rest = route[0], route[1:] + path[1:]
    if rest:
        return dataclasses.replace(obj, **{name: _set(getattr(obj, name), rest, key, value, from_text)})
    kind = typing.get_type_hints(type(obj))[name]
    if not from_text and isinstance(value, Mapping) and _is_config(_unwrap(kind)):
        return dataclasses.replace(obj, **{name: apply_mapping(getattr(obj, name) or _unwrap(kind)(), value,
                                                                prefix=f"{key}.")})
    new = _parse(key, value, kind) if from_text else _coerce(key, value, kind)
    return dataclasses.replace(obj, **{name: new})


def apply_overrides(config, items: Iterable[str]):
    """``config`` with each ``KEY=VALUE`` of ``items`` applied; KEY may be dotted (``arm.margin=0.7``)."""
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        config = _set(config, key.split("."), key, text, from_text=True)
    return config


def apply_mapping(config, mapping: Mapping[str, Any], prefix: str = ""):
    """``config`` with the settings of ``mapping`` (a JSON object: dotted keys or nested objects)."""
    if not isinstance(mapping, Mapping):
        raise ValueError(f"{prefix.rstrip('.') or 'settings'}: expected an object of settings, got {mapping!r}")
    for key, value in mapping.items():
        config = _set(config, key.split("."), prefix + key, value, from_text=False)
    return config


def read_config_file(path, flag: str = "--config") -> dict:
    """The JSON object in ``path`` (errors name ``flag`` and the file)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"{flag}: no such file {path}")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{flag}: {path} is not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{flag}: {path} must hold a JSON object of settings")
    return data


def add_override_flags(parser: argparse.ArgumentParser, example: str = "arm.margin=0.7") -> None:
    """``--config FILE.json`` and ``--set KEY=VALUE`` (repeatable), as every command takes them."""
    parser.add_argument("--config", dest="config_file", default=None, metavar="FILE.json",
                        help="settings file: a JSON object of setting names (as the flags, or dotted into "
                             "nested settings, or nested objects); the flags given override it")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help=f"override one setting by its dotted name, after the file and the flags, e.g. --set "
                             f"{example} (repeatable)")


def resolve_config(cls, args: argparse.Namespace, base=None, prefix: str = ""):
    """``cls``'s settings from ``args``: defaults (or ``base``) < ``--config`` < flags < ``--set``."""
    config = base if base is not None else cls()
    path = getattr(args, "config_file", None)
    if path is not None:
        try:
            config = apply_mapping(config, read_config_file(path))
        except ValueError as exc:
            msg = str(exc)
            raise ValueError(msg if msg.startswith("--config") else f"--config {path}: {msg}") from None
    config = config_from_args(cls, args, config, prefix)
    return apply_overrides(config, getattr(args, "overrides", None) or ())


# ---------------------------------------------------------------- preset settings


def optional_view(cls, names: Iterable[str], name: str, keep_defaults: Iterable[str] = (),
                  default_text: str = "the preset's", helps: Mapping[str, str] | None = None):
    """A frozen dataclass ``name`` of ``cls``'s fields ``names``, each defaulting to None (unset: the
    preset's own value) except ``keep_defaults``, with ``cls``'s help, choices and range checks.

    For commands that configure any preset (``flexjax simulate --preset ...``), where
    :class:`~flexjax.plants.arm_config.ArmConfig`'s own defaults would override the preset's.
    """
    keep = set(keep_defaults)
    hints = typing.get_type_hints(cls)
    by_name = {f.name: f for f in dataclasses.fields(cls)}
    spec = []
    for n in names:
        f = by_name[n]
        meta = dict(f.metadata)
        if helps and n in helps:
            meta["help"] = helps[n]
        if n in keep:
            spec.append((n, hints[n], dataclasses.field(default=f.default, metadata=meta)))
        else:
            meta.setdefault("default_text", default_text)
            spec.append((n, typing.Optional[hints[n]], dataclasses.field(default=None, metadata=meta)))

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            meta = f.metadata
            if "choices" in meta:
                validate.choice(f.name, value, tuple(meta["choices"]))
            elif _unwrap(hints[f.name]) is bool:
                validate.boolean(f.name, value)
            elif "low" in meta or "high" in meta:
                lo, hi = meta.get("low", -math.inf), meta.get("high", math.inf)
                if _unwrap(hints[f.name]) is int:
                    validate.integer(f.name, value, lo, hi)
                else:
                    validate.in_range(f.name, value, lo, hi, lo_open=meta.get("low_open", False))

    return dataclasses.make_dataclass(name, spec, frozen=True, namespace={"__post_init__": __post_init__,
                                                                          "__module__": __name__})


def given_fields(config) -> dict:
    """The fields of ``config`` that are set (not None)."""
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config) if getattr(config, f.name) is not None}
