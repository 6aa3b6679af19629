"""flexjax._util.xla_flags: importing flexjax changes nothing; ``flexjax.set_cpu_xla_flags()`` (which
the CLI calls first) sets the CPU fusion and scheduler flags, only when safe and wanted."""

import os
import subprocess
import sys

import pytest

from flexjax._util import xla_flags


def _fresh(code: str, *args: str, **env) -> str:
    full = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "FLEXJAX_XLA_CPU_FUSION")}
    full.update(env)
    return subprocess.run([sys.executable, "-c", code, *args], env=full, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_importing_flexjax_changes_nothing_in_the_process():
    code = ("import os, jax; before = (os.environ.get('XLA_FLAGS'), jax.config.x64_enabled, "
            "hasattr(jax, 'device_put_replicated'), os.environ.get('MUJOCO_GL')); "
            "import flexjax, flexjax.plants.mjx_arm, flexjax.viz.render, flexjax.rl.agents.ppo; "
            "after = (os.environ.get('XLA_FLAGS'), jax.config.x64_enabled, "
            "hasattr(jax, 'device_put_replicated'), os.environ.get('MUJOCO_GL')); "
            "print(before == after, before)")
    out = _fresh(code, JAX_PLATFORMS="cpu")
    assert out.startswith("True (None, False, False, None)"), out


def test_set_cpu_xla_flags_sets_the_flag_and_jax_compiles_with_it():
    out = _fresh("import flexjax, os, jax, jax.numpy as jnp; flexjax.set_cpu_xla_flags(); print(os.environ['XLA_FLAGS']); "
                 "print(float(jax.jit(lambda x: jnp.sin(x) * 2)(1.0)))", JAX_PLATFORMS="cpu")
    flags, value = out.splitlines()
    assert flags == xla_flags.cpu_flags()
    assert float(value) == pytest.approx(2 * 0.8414709848)


def test_user_choices_win():
    out = _fresh("import flexjax, os; flexjax.set_cpu_xla_flags(); print(os.environ['XLA_FLAGS'])", JAX_PLATFORMS="cpu",
                 XLA_FLAGS="--xla_disable_hlo_passes=foo")
    assert out == "--xla_disable_hlo_passes=foo " + xla_flags.CPU_SCHEDULER_FLAG
    out = _fresh("import flexjax, os; flexjax.set_cpu_xla_flags(); print(os.environ.get('XLA_FLAGS', ''))", JAX_PLATFORMS="cpu",
                 FLEXJAX_XLA_CPU_FUSION="1")
    assert out == xla_flags.CPU_SCHEDULER_FLAG  # the deadlock workaround stays
    mine = "--xla_cpu_enable_concurrency_optimized_scheduler=true"
    out = _fresh("import flexjax, os; flexjax.set_cpu_xla_flags(); print(os.environ.get('XLA_FLAGS', ''))", JAX_PLATFORMS="cpu",
                 FLEXJAX_XLA_CPU_FUSION="1", XLA_FLAGS=mine)
    assert out == mine


def test_other_flags_are_kept():
    out = _fresh("import flexjax, os; flexjax.set_cpu_xla_flags(); print(os.environ['XLA_FLAGS'])", JAX_PLATFORMS="cpu",
                 XLA_FLAGS="--xla_force_host_platform_device_count=2")
    assert out == "--xla_force_host_platform_device_count=2 " + xla_flags.cpu_flags()


def test_not_set_for_an_accelerator_or_after_the_backend_started():
    out = _fresh("import flexjax, os; flexjax.set_cpu_xla_flags(); print(os.environ.get('XLA_FLAGS', ''))", JAX_PLATFORMS="cuda")
    assert out == ""
    out = _fresh("import jax; jax.devices(); import flexjax, os; flexjax.set_cpu_xla_flags(); print(os.environ.get('XLA_FLAGS', ''))",
                 JAX_PLATFORMS="cpu")
    assert out == ""


def test_will_run_on_cpu_reads_jax_platforms(monkeypatch):
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    assert xla_flags.will_run_on_cpu()
    monkeypatch.setenv("JAX_PLATFORMS", "cuda,cpu")
    assert not xla_flags.will_run_on_cpu()


def test_fusion_on_for_analytic_plants_and_the_chain_step_and_it_fuses():
    import jax
    import jax.numpy as jnp

    from flexjax.plants.flexjoint import FlexJointPlant
    from flexjax.plants.mjx_arm import ArmPlant
    from flexjax.plants.modal import ModalBeamPlant
    from flexjax.plants.rayleigh import RayleighChordPlant

    for plant in (ModalBeamPlant(), RayleighChordPlant(n_links=1), FlexJointPlant()):
        assert xla_flags.compiler_options(plant) == xla_flags.FUSION_ON
    assert xla_flags.compiler_options() == xla_flags.FUSION_ON
    assert xla_flags.compiler_options(object()) is None  # a plant that declares nothing: the process default
    from flexjax.model.params import sasaki_two_link

    spec, prm = sasaki_two_link(segments=1)
    assert xla_flags.compiler_options(ArmPlant(spec, prm, dynamics="mjx")) is None  # mjx.step keeps fusion off (docs/design.md, "CPU fusion off for MJX")
    assert xla_flags.compiler_options(ArmPlant(spec, prm, dynamics="chain")) == xla_flags.FUSION_ON  # entry 13

    # The session runs with fusion disabled (conftest sets the flags first); FUSION_ON brings it back.
    f = lambda x: jnp.sum(jnp.sin(x) * jnp.cos(x) + x**2)  # noqa: E731
    x = jnp.ones(64)
    plain = jax.jit(f).lower(x).compile().as_text()
    fused = jax.jit(f, compiler_options=xla_flags.FUSION_ON).lower(x).compile().as_text()
    assert "fused_computation" not in plain
    assert "fused_computation" in fused
    assert float(jax.jit(f, compiler_options=xla_flags.FUSION_ON)(x)) == pytest.approx(float(f(x)))


def test_fuse_this_process_takes_back_only_its_own_flag_and_only_before_jax_starts():
    out = _fresh("import flexjax, os; from flexjax._util import xla_flags as x; x.apply(); print(x.fuse_this_process()); "
                 "print(os.environ['XLA_FLAGS']); print(x.fuse_this_process())", JAX_PLATFORMS="cpu")
    assert out.splitlines() == ["True", xla_flags.CPU_SCHEDULER_FLAG, "False"]
    mine = xla_flags.CPU_FUSION_FLAG
    out = _fresh("import flexjax, os; from flexjax._util import xla_flags as x; x.apply(); print(x.fuse_this_process()); "
                 "print(os.environ['XLA_FLAGS'])", JAX_PLATFORMS="cpu", XLA_FLAGS=mine)
    assert out.splitlines() == ["False", mine + " " + xla_flags.CPU_SCHEDULER_FLAG]
    out = _fresh("import flexjax, jax; jax.devices(); from flexjax._util import xla_flags as x; x.apply(); print(x.fuse_this_process())",
                 JAX_PLATFORMS="cpu")
    assert out == "False"


# flexjax train: XLA_FLAGS as run_training sees them (stubbed: nothing trains or compiles)
_TRAIN_FLAGS = ("import os, sys, flexjax, flexjax.rl.train as t; "
                "t.run_training = lambda c: print(os.environ.get('XLA_FLAGS', '')); "
                "from flexjax.cli.main import main; sys.exit(main(sys.argv[1:]))")


# [] : the default dynamics, "auto", resolves to the chain step without starting JAX's backend
@pytest.mark.parametrize("args, fused", [(["--env", "toy"], True), (["--dynamics", "chain"], True),
                                         (["--dynamics", "mjx"], False), ([], True)])
def test_train_turns_fusion_on_for_jobs_without_mjx(tmp_path, args, fused):
    out = _fresh(_TRAIN_FLAGS, "train", *args, "--out", str(tmp_path / "run"), JAX_PLATFORMS="cpu")
    assert (xla_flags.CPU_FUSION_FLAG not in out) == fused and xla_flags.CPU_SCHEDULER_FLAG in out
