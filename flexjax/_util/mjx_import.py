"""``mujoco.mjx``, imported without its stdout notice about an absent Warp.

mujoco-mjx 3.17 *prints* ``Failed to import warp: No module named 'warp'`` (and
the same for ``mujoco_warp``) to stdout when it is imported without the
optional Warp backend, which flexjax does not need. On stdout that line lands in
every CLI run's output and in anything a user pipes or parses. Brax's env
modules import mjx too, so flexjax imports it through :func:`import_mjx` before
either is used. A notice other than "Warp is not installed" (Warp present but
failing to load, say) is passed on, to stderr.
"""

from __future__ import annotations

import contextlib
import functools
import io
import sys

_ABSENT_WARP = ("Failed to import warp: No module named 'warp'",
                "Failed to import mujoco_warp: No module named 'warp'")


@functools.cache
def import_mjx():
    """Import and return ``mujoco.mjx`` (once per process; later calls are free)."""
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        from mujoco import mjx
    other = [line for line in captured.getvalue().splitlines() if line.strip() and line.strip() not in _ABSENT_WARP]
    if other:
        print("\n".join(other), file=sys.stderr)
    return mjx
