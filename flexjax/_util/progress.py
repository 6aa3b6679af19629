"""Progress bars for long work (simulate, train, tune, identify, eval, bench).

One entry point, :func:`progress`, over tqdm. A bar is drawn only when the stream is a terminal and
the caller did not ask for quiet; otherwise the same calls do nothing, so logs, CI and pipes stay
clean. ``FLEXJAX_PROGRESS=1`` forces bars on (e.g. under ``tee``), ``FLEXJAX_PROGRESS=0`` off.
"""
from __future__ import annotations

import os
import sys
from typing import Iterable, TypeVar

T = TypeVar("T")

__all__ = ["progress", "bars_enabled"]


def bars_enabled(quiet: bool = False, stream=None) -> bool:
    """Whether a bar would be drawn: not quiet, and the stream is a terminal (or forced by env)."""
    if quiet:
        return False
    forced = os.environ.get("FLEXJAX_PROGRESS", "").strip()
    if forced in ("0", "1"):
        return forced == "1"
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or replaced streams
        return False


class _Silent:
    """What :func:`progress` returns when bars are off: the same interface, doing nothing."""

    def __init__(self, iterable=None, total=None):
        self._iterable = iterable
        self.total = total
        self.n = 0

    def __iter__(self):
        for item in self._iterable if self._iterable is not None else ():
            self.n += 1
            yield item

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def update(self, n: float = 1) -> None:
        self.n += n

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        pass

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:
        pass

    def write(self, s: str) -> None:
        print(s, file=sys.stderr)

    def close(self) -> None:
        pass


def progress(iterable: Iterable[T] | None = None, *, total: float | None = None, desc: str = "",
             unit: str = "it", quiet: bool = False, stream=None):
    """A progress bar over ``iterable`` (or a manual one with ``total`` and ``.update(n)``).

    Use it as an iterator or as a context manager; ``set_postfix_str`` shows a live figure (a loss,
    a return). Drawn on stderr only when :func:`bars_enabled`; a silent stand-in otherwise.
    """
    if not bars_enabled(quiet, stream):
        return _Silent(iterable, total)
    from tqdm.auto import tqdm  # imported only when a bar is drawn

    return tqdm(iterable, total=total, desc=desc, unit=unit, file=stream or sys.stderr,
                dynamic_ncols=True, leave=False)
