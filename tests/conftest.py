"""Test set-up: float64 available, and a project-local persistent compile cache.

MJX compiles slowly on CPU; the cache in ``.jax_cache/`` (git-ignored) makes
re-runs fast. CI keeps it between steps of one run only.

The tests compile far more than they run, so LLVM's backend optimisation is
off for them (``--xla_backend_optimization_level=0``; XLA's own HLO passes are
unchanged). Measured on the 2-core CPU: a cold suite 1021 -> 925 s, the chain
step's compile 20 -> 11 s; a 100-step rollout of the two-link arm is bitwise
the same with the chain step and within 3e-16 m (rounding) with mjx.step. An
``XLA_FLAGS`` of your own that sets the level wins.
"""

import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import flexjax  # noqa: E402

flexjax.set_cpu_xla_flags()  # before JAX starts, as the flexjax command does (flexjax/_util/xla_flags.py)
import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

# FLEXJAX_TEST_CACHE: another cache folder (e.g. an empty one, to time cold compiles)
_CACHE = pathlib.Path(os.environ.get("FLEXJAX_TEST_CACHE") or pathlib.Path(__file__).resolve().parent.parent / ".jax_cache")
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
# The same cache for the flexjax subprocesses some tests start (doc examples, CLI runs).
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
# Start the backend now, with the fusion-off flags flexjax set: otherwise the first test that
# trains in-process (flexjax._util.xla_flags.fuse_this_process) would turn fusion on for the whole session.
jax.devices()


@pytest.fixture
def saved_bytes_per_step():
    """``f(loss, x, T)``: bytes per step that ``jax.vjp(loss, x)`` keeps for the backward pass in
    arrays stacked over ``T`` steps (traced with ``jax.eval_shape``, nothing runs)."""

    def measure(loss, x, T: int) -> float:
        leaves = jax.tree_util.tree_leaves(jax.eval_shape(lambda y: jax.vjp(loss, y)[1], x))
        return sum(int(np.prod(a.shape)) * a.dtype.itemsize for a in leaves if a.shape[:1] == (T,)) / T

    return measure
