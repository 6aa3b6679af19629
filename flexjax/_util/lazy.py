"""Lazy public names for a package ``__init__`` (PEP 562), so that importing flexjax stays cheap."""

from __future__ import annotations

import importlib
from typing import Callable


def lazy_exports(package: str, modules: str) -> tuple[dict[str, str], Callable[[str], object],
                                                     Callable[[], list[str]]]:
    """``(exports, __getattr__, __dir__)`` for ``package``, whose public names live in other modules.

    ``modules`` has one line per module, ``module: name name ...``; ``name=attribute`` exports
    the module's ``attribute`` as ``name``. ``exports`` maps each public name to ``"module"`` or
    ``"module:attribute"``. A name is imported the first time it is read and then cached in the
    package's namespace.
    """
    exports = {}
    pairs = (line.split(":", 1) for line in modules.strip().splitlines())
    for module, names in ((m.strip(), n) for m, n in pairs):
        for item in names.split():
            name, _, attribute = item.partition("=")
            exports[name] = f"{module}:{attribute}" if attribute else module

    def __getattr__(name: str):
        target = exports.get(name)
        if target is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module, _, attribute = target.partition(":")
        value = getattr(importlib.import_module(module), attribute or name)
        setattr(importlib.import_module(package), name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(exports)

    return exports, __getattr__, __dir__
