"""XLA options flexjax needs on the CPU backend, applied before JAX starts it.

XLA's CPU instruction fusion (the HLO pass named ``fusion``) fuses a producer
into each of its consumers, recomputing it. Along the body chain of a segment
arm (MJX kinematics is a chain of ``2 * segments + 3`` quaternion/frame
products) the recomputation grows exponentially with the chain's depth, so on
a CPU the pass is disabled for the MJX arm (docs/design.md, "CPU fusion off
for MJX", has the measurements).

Second flag: ``--xla_cpu_enable_concurrency_optimized_scheduler=false``. With
XLA:CPU's concurrency-optimised scheduler, running the MJX arm's rollout
deadlocked at random, every worker thread idle (docs/design.md, "The XLA:CPU
scheduler off"). ``FLEXJAX_XLA_CPU_FUSION=1`` does
not remove it; setting the flag yourself in ``XLA_FLAGS`` does.

The GPU backends fuse with a cost model (priority fusion) and are not touched.
Importing flexjax changes nothing: :func:`apply` (public as
``flexjax.set_cpu_xla_flags``) is an explicit call, made by the ``flexjax``
command before anything starts JAX and by library users who run the MJX arm on
a CPU. It sets the flags only when JAX will run on the CPU (``JAX_PLATFORMS=cpu``,
or no GPU/TPU plugin installed) and its backend has not been initialised yet.
Set ``FLEXJAX_XLA_CPU_FUSION=1`` to keep XLA's default fusion.

The analytic plants (modal beam, Rayleigh chord model, flexible joint) have no
deep body chain and lose from the unfused code: a jit of their code takes
:func:`compiler_options` (``FUSION_ON``), which turns the pass back on for that
one computation (docs/design.md, "Analytic plants: fusion on, matrices compiled
once").
"""

from __future__ import annotations

import importlib.metadata
import os

CPU_DISABLED_PASSES = ("fusion",)
# XLA:CPU's concurrency-optimised HLO scheduler: with it, jax 0.10.2 deadlocks at random while
# running the MJX arm's rollout (every worker thread idle, the result never signalled; seen from
# batch 64 with 4 fitted segments per link: 6 of 6 runs hung, 0 of 5 with the scheduler off, same
# run time). Set whatever the fusion choice; a user's own setting of it wins.
CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
CPU_FUSION_FLAG = "--xla_disable_hlo_passes=" + ",".join(CPU_DISABLED_PASSES)
_ACCELERATOR_PLUGINS = ("jax-cuda", "jax_cuda", "jax-rocm", "jax_rocm", "libtpu")


def _accelerator_plugin_installed() -> bool:
    for dist in importlib.metadata.distributions():
        name = (dist.metadata["Name"] or "").lower()
        if name.startswith(_ACCELERATOR_PLUGINS):
            return True
    return False


def will_run_on_cpu() -> bool:
    """True when JAX's default backend will be the CPU."""
    platforms = os.environ.get("JAX_PLATFORMS", "").strip().lower()
    if platforms:
        return platforms.split(",")[0] == "cpu"
    return not _accelerator_plugin_installed()


# compiler_options of one jax.jit that runs no MJX: XLA's passes as by default (fusion on).
FUSION_ON = {"xla_disable_hlo_passes": ""}


def compiler_options(plant=None) -> dict | None:
    """``compiler_options`` for a ``jax.jit`` of code that runs ``plant``.

    ``FUSION_ON`` for a plant that declares ``cpu_fusion = True`` (the analytic
    plants) or for ``plant=None`` (code with no plant, e.g. the Riccati solver);
    None (the process default, fusion off on a CPU) for the MJX arm. Harmless on a
    GPU, whose default is the same."""
    return FUSION_ON if plant is None or getattr(plant, "cpu_fusion", False) else None


def cpu_flags() -> str:
    return CPU_FUSION_FLAG + " " + CPU_SCHEDULER_FLAG


_fusion_flag_set_by_apply = False  # so that fuse_this_process never removes a user's own flag


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge  # private, but the only way to know

        return xla_bridge.backends_are_initialized()
    except (ImportError, AttributeError):
        return False


def apply() -> bool:
    """Add :func:`cpu_flags` to ``XLA_FLAGS`` if JAX will start on the CPU. Returns True if any was set."""
    if not will_run_on_cpu():
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    add = []
    # the user's own choice of passes, or FLEXJAX_XLA_CPU_FUSION=1, keeps XLA's fusion
    if os.environ.get("FLEXJAX_XLA_CPU_FUSION") != "1" and "--xla_disable_hlo_passes" not in flags:
        add.append(CPU_FUSION_FLAG)
    if CPU_SCHEDULER_FLAG.split("=")[0] not in flags:
        add.append(CPU_SCHEDULER_FLAG)
    if not add or _backend_started():  # started: too late, XLA parsed XLA_FLAGS already
        return False
    os.environ["XLA_FLAGS"] = " ".join([flags, *add]).strip()
    global _fusion_flag_set_by_apply
    _fusion_flag_set_by_apply = CPU_FUSION_FLAG in add
    return True


def fuse_this_process() -> bool:
    """Take back the fusion flag that :func:`apply` set, if JAX's backend has not started yet.

    For a process none of whose computations runs MJX, where jits that flexjax
    does not own (brax PPO's) cannot be given :func:`compiler_options`: ``flexjax
    train`` of the toy env or of the reach arm on the chain step (``dynamics='chain'``, or ``'auto'`` for a hinge arm).
    Brax PPO on the chain-step arm trains several times faster so (docs/design.md,
    "CPU fusion off for MJX"). A fusion flag of the user's own is left alone. True if the
    flag was removed.
    """
    global _fusion_flag_set_by_apply
    flags = os.environ.get("XLA_FLAGS", "").split()
    if not _fusion_flag_set_by_apply or CPU_FUSION_FLAG not in flags or _backend_started():
        return False
    os.environ["XLA_FLAGS"] = " ".join(f for f in flags if f != CPU_FUSION_FLAG)
    _fusion_flag_set_by_apply = False
    return True
