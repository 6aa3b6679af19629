"""Every command's settings: flags derived from its config dataclass, ``--config FILE.json`` and
``--set KEY=VALUE`` (defaults < file < flags < --set), and bad keys named with the keys allowed.
Parsing only: nothing here starts JAX."""

import dataclasses
import json

import pytest

from flexjax.cli import main as cli
from flexjax.cli.config_args import apply_mapping, apply_overrides, resolve_config

# command, the arguments it needs besides settings, its config class (module, name), a flag given,
# a file's settings, a --set, and what the resolved config holds then (dotted name -> value)
CASES = [
    ("simulate", [], ("simulate", "SimulateConfig"), ["--segments", "2"],
     {"hold": 0.5, "arm": {"joint_type": "hinge3"}}, "arm.spring_layout=uniform",
     {"arm.segments": 2, "hold": 0.5, "arm.joint_type": "hinge3", "arm.spring_layout": "uniform", "back": 3.0}),
    ("modes", [], ("modes", "ModesConfig"), ["--convergence", "2", "3"],
     {"arm.segments": 3, "posture": [0, 20, 30]}, "arm.calibrated=false",
     {"convergence": (2, 3), "arm.segments": 3, "posture": (0.0, 20.0, 30.0), "arm.calibrated": False}),
    ("render", ["--from", "simulate"], ("render", "RenderConfig"), ["--fps", "12"],
     {"engine": "mujoco", "segments": 2}, "size=320x240",
     {"fps": 12.0, "engine": "mujoco", "arm.segments": 2, "size": "320x240", "hold": 1.0}),
    ("eval", ["--policy", "p.npz"], ("evaluate", "EvalCommandConfig"), ["--episodes", "4"],
     {"held-out": 2, "arm.segments": 3}, "seed=7",
     {"episodes": 4, "held_out": 2, "arm.segments": 3, "seed": 7, "action_rule": "mean"}),
    ("tune", ["dsfb"], ("tune", "TuneCommandConfig"), ["--steps", "3"],
     {"gradient": "remat", "lr": 1}, "horizon=20",
     {"steps": 3, "gradient": "remat", "lr": 1.0, "horizon": 20, "plant": "modal"}),
    ("identify", ["calibrate"], ("identify", "IdentifyCommandConfig"), ["--steps", "5"],
     {"arm": {"segments": 2}}, "arm.spring_layout=uniform",
     {"steps": 5, "arm.segments": 2, "arm.spring_layout": "uniform", "ad_mode": "auto"}),
    ("export", ["--checkpoint", "ck"], ("export", "ExportCommandConfig"), ["--overwrite"],
     {"format": "onnx"}, "action_rule=expected",
     {"overwrite": True, "format": "onnx", "action_rule": "expected", "out": None}),
    ("bench", [], None, ["--batch-sizes", "1,8"],
     {"steps": 5, "arm": {"segments": 1}, "sections": ["physics"]}, "arm.chain_sums=unrolled",
     {"batch_sizes": (1, 8), "steps": 5, "arm.segments": 1, "sections": ("physics",),
      "arm.chain_sums": "unrolled", "repeats": 3}),
]


def _config_class(where):
    import importlib

    if where is None:
        from flexjax.bench import BenchConfig

        return BenchConfig
    module, name = where
    return getattr(importlib.import_module(f"flexjax.cli.commands.{module}"), name)


def _get(config, dotted):
    for part in dotted.split("."):
        config = getattr(config, part)
    return config


def _parse(command, argv):
    return cli.build_parser(load=command).parse_args([command, *argv])


@pytest.mark.parametrize("command, needed, where, flag, file_settings, override, expected", CASES,
                         ids=[c[0] for c in CASES])
def test_file_flags_and_set_land_in_the_config(tmp_path, command, needed, where, flag, file_settings, override,
                                               expected):
    path = tmp_path / "settings.json"
    path.write_text(json.dumps(file_settings))
    args = _parse(command, [*needed, "--config", str(path), *flag, "--set", override])
    config = resolve_config(_config_class(where), args)
    for name, value in expected.items():
        assert _get(config, name) == value, name


@pytest.mark.parametrize("command, needed", [(c[0], c[1]) for c in CASES] + [("train", [])],
                         ids=[c[0] for c in CASES] + ["train"])
def test_a_bad_key_is_a_clean_error_naming_it_and_the_allowed_keys(tmp_path, capsys, command, needed):
    assert cli.main([command, *needed, "--set", "nosuch=1"]) == 2
    err = capsys.readouterr().err
    assert "nosuch: unknown setting (known: " in err and "Traceback" not in err, err
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"nosuch": 1}))
    assert cli.main([command, *needed, "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert "nosuch: unknown setting (known: " in err and "Traceback" not in err, err


def test_precedence_is_defaults_file_flags_set(tmp_path):
    from flexjax.cli.commands.simulate import SimulateConfig

    path = tmp_path / "s.json"
    path.write_text(json.dumps({"hold": 1.0, "back": 2.0, "arm.segments": 3}))
    config = resolve_config(SimulateConfig, _parse("simulate", ["--config", str(path), "--back", "4",
                                                                "--set", "arm.segments=5", "--set", "arm.segments=6"]))
    assert (config.hold, config.back, config.arm.segments, config.tip_mass) == (1.0, 4.0, 6, None)


def test_errors_name_the_key_and_the_field():
    from flexjax.cli.commands.simulate import SimulateConfig

    config = SimulateConfig()
    with pytest.raises(ValueError, match=r"arm\.nope: unknown setting \(known: calibrated, dynamics, joint_type"):
        apply_overrides(config, ["arm.nope=1"])
    with pytest.raises(ValueError, match="hold: cannot read 'x' as float"):
        apply_overrides(config, ["hold=x"])
    with pytest.raises(ValueError, match=r"segments: must be an integer in \[1, 64\], got 0"):
        apply_overrides(config, ["arm.segments=0"])
    with pytest.raises(ValueError, match="joint_type: must be one of"):
        apply_mapping(config, {"arm": {"joint_type": "spring"}})
    with pytest.raises(ValueError, match="hold: expected float, got 'long'"):
        apply_mapping(config, {"hold": "long"})
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        apply_overrides(config, ["hold"])


def test_config_file_errors_name_the_file(tmp_path, capsys):
    missing = tmp_path / "none.json"
    assert cli.main(["modes", "--config", str(missing)]) == 2
    assert f"--config: no such file {missing}" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    assert cli.main(["modes", "--config", str(bad)]) == 2
    assert "must hold a JSON object" in capsys.readouterr().err


def test_the_preset_commands_leave_unset_arm_settings_to_the_preset():
    """simulate / modes / render take ArmConfig's flags, but an unset one is the preset's, not ArmConfig's."""
    from flexjax.cli.commands.modes import ModesConfig
    from flexjax.cli.commands.simulate import SimulateConfig
    from flexjax.plants.arm_config import ArmConfig

    for cls in (SimulateConfig, ModesConfig):
        arm = cls().arm
        assert (arm.segments, arm.calibrated, arm.joint_type, arm.spring_layout) == (None,) * 4
        for f in dataclasses.fields(arm):  # the same help and choices as ArmConfig's field
            own = next(g for g in dataclasses.fields(ArmConfig) if g.name == f.name)
            assert f.metadata.get("choices") == own.metadata.get("choices")
    assert SimulateConfig().arm.dynamics == ArmConfig().dynamics


def test_train_config_file_takes_dotted_and_nested_keys(tmp_path):
    from flexjax.cli.commands import train as train_cmd

    path = tmp_path / "job.json"
    path.write_text(json.dumps({"arm.margin": 0.7, "arm": {"segments": 2}, "agent.max_kl": 0.02, "env": "toy"}))
    job = train_cmd.resolve(_parse("train", ["--config", str(path), "--set", "arm.segments=3"]))
    assert (job.arm.margin, job.arm.segments, dict(job.agent), job.env) == (0.7, 3, {"max_kl": 0.02}, "toy")
