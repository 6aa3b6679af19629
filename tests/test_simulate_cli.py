"""``flexjax simulate``'s preset choice: the calibrated two-link arm by default."""

import numpy as np
import pytest

from flexjax.cli.commands.simulate import calibration_kwargs
from flexjax.model.params import sasaki_two_link
from flexjax.viz.render import preview_step_experiment
from flexjax.plants.simulate import StepExperiment, summarize


def test_calibration_flag():
    assert calibration_kwargs("sasaki_two_link", None) == {"calibrated": True}
    assert calibration_kwargs("sasaki_two_link", False) == {"calibrated": False}
    assert calibration_kwargs("composite_one_link", None) == {}
    with pytest.raises(ValueError, match="--calibrated"):
        calibration_kwargs("composite_one_link", True)


def test_cli_rejects_calibrated_for_presets_without_one(capsys):
    from flexjax.cli.main import main

    assert main(["simulate", "--preset", "composite_one_link", "--calibrated"]) == 2
    assert "--calibrated" in capsys.readouterr().err


def test_default_step_experiment_shows_the_published_first_mode():
    # The two-link arm (docs/physics.md): link-1 strain oscillates at about 3 Hz. The default 3 s hold resolves 1/3 Hz.
    # C MuJoCo runs the same model and servo as the MJX plant (tests/test_render.py checks 1e-10).
    experiment = StepExperiment(moves=tuple(np.deg2rad([0.0, 20.0, 30.0])), hold=3.0, back=0.0)
    first_peak = {}
    for calibrated in (True, False):
        spec, prm = sasaki_two_link(**calibration_kwargs("sasaki_two_link", None if calibrated else False))
        result = preview_step_experiment(spec, prm, experiment)
        first_peak[calibrated] = summarize(result, experiment, spec.control_dt)["strain_peaks_hz"][0]
    assert abs(first_peak[True] - 3.0) < 0.34, first_peak
    assert first_peak[False] < 2.2, first_peak  # the source's 23 N m/rad drives: 1.5-1.7 Hz


def test_modes_cli_uses_the_calibrated_drives_by_default(tmp_path):
    import json

    from flexjax.cli.main import main

    lowest = {}
    for flag in ([], ["--no-calibrated"]):
        out = tmp_path / (flag[0] if flag else "default")
        assert main(["modes", "--convergence", *flag, "--out", str(out)]) == 0
        saved = json.loads((out / "modes.json").read_text())
        f = np.asarray(saved["freqs_hz"])
        lowest[saved["calibrated"]] = f[f > 1e-6]
    # the calibration's targets (the two-link arm, docs/physics.md: 3, 10, 20 Hz) vs the source's 23 N m/rad drives (1.59 Hz first)
    for target in (3.0, 10.0, 20.0):
        assert np.min(np.abs(lowest[True] - target)) < 0.05 * target, lowest[True][:8]
    assert abs(lowest[False][0] - 1.59) < 0.02, lowest[False][:8]


def test_modes_cli_labels_each_mode_with_where_its_energy_is(tmp_path, capsys):
    import json

    from flexjax.cli.main import main

    assert main(["modes", "--convergence", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    saved = json.loads((tmp_path / "modes.json").read_text())
    f, labels = np.asarray(saved["freqs_hz"]), saved["mode_labels"]
    # joint 1's rotor on its servo gain, and link 1 bending out of the pitch plane
    assert labels[int(np.argmin(np.abs(f - 3.47)))] == "joint 1 motor (z)"
    assert labels[int(np.argmin(np.abs(f - 6.51)))] == "link 1 bending out of plane"
    assert "joint 1 motor (z)" in printed and "bending out of plane" in printed
    share = np.asarray(saved["kinetic_category_share"])
    np.testing.assert_allclose(share[f > 1e-6].sum(axis=1), 1.0, atol=1e-9)


def test_modes_cli_posture_reports_the_tilted_arm(tmp_path, capsys):
    import json

    from flexjax.cli.main import main

    # upright, the held arm keeps the calibration's 3 / 10 / 20 Hz; tilted 20 / 20 deg, the yaw
    # drive's soft spring (0.48 N m/rad, identified upright) meets the leaning arm's inertia
    found = {}
    for posture in (["0", "0", "0"], ["0", "20", "20"]):
        out = tmp_path / "_".join(posture)
        assert main(["modes", "--posture", *posture, "--convergence", "--out", str(out)]) == 0
        saved = json.loads((out / "modes.json").read_text())
        assert saved["posture_deg"] == [float(x) for x in posture]
        found[posture[1]] = (np.asarray(saved["posture_modes"]["freqs_hz"]), saved["posture_modes"]["axes"])
    assert "gravity included" in capsys.readouterr().out
    f, axes = found["0"]
    for target in (3.0, 10.0, 20.0):
        assert np.min(np.abs(f - target)) < 0.05 * target, f[:8]
    assert axes[int(np.argmin(np.abs(f - 20.0)))] == "z" and axes[0] == "x"
    f, axes = found["20"]
    assert axes[0] == "z" and f[0] < 1.0, (f[:4], axes[:4])
    assert main(["modes", "--posture", "0", "20", "--convergence"]) == 2
    assert "--posture: needs 3 motor angles" in capsys.readouterr().err


def test_simulate_steps_the_chain_by_default_and_takes_dynamics(tmp_path, capsys):
    from flexjax.cli.main import main

    out = tmp_path / "sim"
    assert main(["simulate", "--segments", "1", "--hold", "0.1", "--back", "0.05", "--out", str(out)]) == 0
    assert "chain dynamics" in capsys.readouterr().out  # --dynamics auto on a hinge arm
    assert (out / "summary.json").exists() and (out / "timeseries.npz").exists()
    with pytest.raises(SystemExit):
        main(["simulate", "--dynamics", "featherstone"])
    assert "--dynamics" in capsys.readouterr().err
