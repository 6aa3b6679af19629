"""Command-line flags derived from config dataclasses, and dotted ``KEY=VALUE`` overrides.

A field ``segments: int = 5`` with ``metadata={"help": ..., "choices": ...}`` becomes
``--segments N``; a bool becomes ``--name`` / ``--no-name``. Every flag defaults to None, so only
the flags actually given override a config (:func:`config_from_args`). :func:`apply_overrides`
sets nested fields by dotted keys (``arm.segments=4``), parsing each value by its field's type
and naming the key in every error.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing
from typing import Any, Iterable


def _flag(name: str, prefix: str) -> str:
    return "--" + (prefix + name).replace("_", "-")


def add_config_flags(parser: argparse.ArgumentParser, cls, prefix: str = "", skip: Iterable[str] = ()) -> None:
    """Add one flag per field of dataclass ``cls`` (dest = ``prefix + field``), all defaulting to None."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip or "help" not in f.metadata:
            continue
        kind = hints[f.name]
        default = f.default
        help_text = f"{f.metadata['help']} (default {default})"
        dest = prefix + f.name
        if kind is bool:
            parser.add_argument(_flag(f.name, prefix), dest=dest, action=argparse.BooleanOptionalAction,
                                default=None, help=help_text)
        else:
            parser.add_argument(_flag(f.name, prefix), dest=dest, type=kind, default=None,
                                choices=f.metadata.get("choices"), help=help_text)


def config_from_args(cls, args: argparse.Namespace, base=None, prefix: str = ""):
    """``base`` (default ``cls()``) with the fields whose flags were given replaced."""
    given = {f.name: getattr(args, prefix + f.name) for f in dataclasses.fields(cls)
             if getattr(args, prefix + f.name, None) is not None}
    return dataclasses.replace(base if base is not None else cls(), **given)


def _parse(key: str, text: str, kind) -> Any:
    origin = typing.get_origin(kind)
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if text.lower() in ("none", "null") and (origin is typing.Union or kind is type(None)):
        return None
    if origin is typing.Union and len(args) == 1:
        kind = args[0]
    try:
        if kind is bool:
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(f"expected true or false, got {text!r}")
        if kind in (int, float, str):
            return kind(text)
        return json.loads(text)
    except (ValueError, json.JSONDecodeError) as exc:
        raise ValueError(f"{key}: cannot read {text!r} as {getattr(kind, '__name__', kind)} ({exc})") from None


def apply_overrides(config, items: Iterable[str]):
    """``config`` with each ``KEY=VALUE`` of ``items`` applied; KEY may be dotted (``arm.margin=0.7``)."""
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        config = _set(config, key.split("."), key, text)
    return config


def _set(obj, path: list[str], key: str, text: str):
    if not dataclasses.is_dataclass(obj):
        raise ValueError(f"{key}: {type(obj).__name__} has no fields to set")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    name = path[0].replace("-", "_")
    if name not in fields:
        raise ValueError(f"{key}: unknown setting (known: {', '.join(sorted(fields))})")
    if len(path) > 1:
        return dataclasses.replace(obj, **{name: _set(getattr(obj, name), path[1:], key, text)})
    kind = typing.get_type_hints(type(obj))[name]
    return dataclasses.replace(obj, **{name: _parse(key, text, kind)})
