"""Error types of flexjax beyond ``ValueError`` (bad input) and ``OSError`` (files).

The ``flexjax`` command turns each of them into ``flexjax CMD: error: ...`` and a
non-zero exit code (flexjax/cli/main.py); this module imports nothing, so that
numpy-only code (:mod:`flexjax.rl.export`) can raise them too.
"""

from __future__ import annotations


class FlexjaxError(Exception):
    """Base of the errors below."""


class NonFiniteError(FlexjaxError, FloatingPointError):
    """A computed result (loss, gradient, parameter, state, observation) is NaN or infinite.

    ``what`` names the quantity, ``iteration`` the training iteration (or None).
    """

    def __init__(self, message: str, what: str | None = None, iteration: int | None = None):
        super().__init__(message)
        self.what = what
        self.iteration = iteration


class CheckpointError(FlexjaxError, ValueError):
    """A checkpoint (or every checkpoint of a folder) is missing, damaged or does not fit."""


class OutputError(FlexjaxError, ValueError):
    """An output folder or file cannot be written, or holds results that would be replaced."""


class JobsFailed(FlexjaxError):
    """Some jobs of an experiment failed; ``failed`` maps job name -> reason."""

    def __init__(self, message: str, failed: dict | None = None):
        super().__init__(message)
        self.failed = dict(failed or {})
