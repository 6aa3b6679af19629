"""Spring layouts: the fitted table against beam theory (C MuJoCo mass matrix of the built model)."""

import importlib.util
import math
import pathlib

import mujoco
import numpy as np
import pytest

from flexjax.model import convergence
from flexjax.model import params as P
from flexjax.model.layout import Layout
from flexjax.model.mjcf import build_model
from flexjax.model.spec import ArmSpec
from flexjax.model.spring_layout import FITTED, body_lengths, spring_layout

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _clamped_errors(link, n, layout, tip_mass):
    """Errors [3] of the first bending modes vs the Euler-Bernoulli cantilever."""
    spec, prm = P.sasaki_two_link(segments=n, spring_layout=layout)
    table = convergence.convergence_table(spec, prm, link, (n,), tip_mass=tip_mass)
    return np.asarray(table["rows"][0]["rel_error"])


@pytest.mark.parametrize("n", [4, 5, 6, 8])
@pytest.mark.parametrize("link,tip_mass", [(1, 0.1), (0, 0.0), (1, 1.2)])  # 1.2 kg: 20x the rod, outside the fit
def test_fitted_layout_matches_euler_bernoulli_on_three_modes(n, link, tip_mass):
    err = _clamped_errors(link, n, "fitted", tip_mass)
    assert np.all(np.abs(err) < 0.01), err


def test_fitted_layout_beats_uniform_at_equal_cost():
    fitted, uniform = _clamped_errors(1, 5, "fitted", 0.1), _clamped_errors(1, 5, "uniform", 0.1)
    assert np.max(np.abs(uniform)) > 0.04  # uniform 5 segments: +4.4 % on mode 3
    assert np.max(np.abs(fitted)) < 0.25 * np.max(np.abs(uniform))
    spec_u, _ = P.sasaki_two_link(segments=5, spring_layout="uniform")
    spec_f, _ = P.sasaki_two_link(segments=5, spring_layout="fitted")
    assert Layout.of(spec_u).nv == Layout.of(spec_f).nv  # same bodies and joints


def test_presets_and_arm_config_default_to_four_fitted_segments_within_one_percent():
    # every link of every preset clamped with its real tip load: link 1 of the two-link arm
    # carries the joint-3 motor, link 2 and the payload; 3 fitted segments would be 7 % off
    from flexjax.plants.arm_config import ArmConfig

    assert (ArmConfig().segments, ArmConfig().spring_layout) == (4, "fitted")
    assert ArmConfig().spec_params()[0] == P.sasaki_two_link()[0]
    for name in P.PRESETS:
        spec, prm = P.preset(name)
        assert spec.spring_layout == "fitted" and set(spec.segments) == {4}, name
        for link in range(spec.n_links):
            loads = [None]  # the table's default: the payload on the last link, none elsewhere
            if link < spec.n_links - 1:
                loads.append(float(prm.elbow_mass[link]) + float(np.sum(prm.link_mass[link + 1:])) + float(prm.tip_mass))
            for load in loads:
                table = convergence.convergence_table(spec, prm, link, (3, 4), tip_mass=load)
                three, four = (np.abs(r["rel_error"]) for r in table["rows"])
                assert np.max(four) < 0.01 and np.max(three) > 0.05, (name, link, load, four, three)
    spec, _ = P.sasaki_two_link(segments=11, spring_layout="uniform")  # uniform stays an option
    assert spec.spring_layout == "uniform"


@pytest.mark.parametrize("layout", ["uniform", "fitted"])
def test_built_model_places_springs_and_mass_as_the_table_says(layout):
    n = 5
    spec, prm = P.sasaki_two_link(segments=n, spring_layout=layout)
    m = build_model(spec, prm, timestep=1e-4)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    lay = Layout.of(spec)
    positions, factors = spring_layout(layout, n)
    pitch = 0.44 / n
    for link in range(2):
        springs = [j for j in lay.joints if j.kind == "spring" and j.link == link and j.axis == "x"]
        z = [d.xanchor[m.joint(j.name).id][2] - 0.44 * link for j in springs]
        np.testing.assert_allclose(z, positions * pitch, atol=1e-12)
        ei = float(prm.youngs_modulus[link]) * math.pi * float(prm.section_size[link][0]) ** 4 / 64
        np.testing.assert_allclose([m.jnt_stiffness[m.joint(j.name).id] for j in springs], factors * ei / pitch, rtol=1e-9)
        rod = [m.body(b).id for b, li in zip(lay.bodies, lay.body_link) if li == link]
        extra = float(prm.elbow_mass[0]) if link == 0 else float(prm.tip_mass)
        assert math.isclose(m.body_mass[rod].sum(), float(prm.link_mass[link]) + extra, rel_tol=1e-9)
    np.testing.assert_allclose(d.site("tip").xpos, [0, 0, 0.88], atol=1e-12)
    np.testing.assert_allclose(body_lengths(layout, n).sum(), n)


def test_bad_layouts_are_refused_with_the_field_named():
    with pytest.raises(ValueError, match="spring_layout: expected one of"):
        ArmSpec(spring_layout="bent")
    with pytest.raises(ValueError, match=r"spring_layout='fitted'.*1\.\.8 segments.*got 9"):
        ArmSpec(segments=(9, 9), spring_layout="fitted")


def test_fit_script_model_reproduces_the_table_errors():
    # The dimensionless chain of scripts/fit_spring_layout.py, evaluated on the
    # shipped table (no re-fit): its worst errors are the ones the table states.
    spec_ = importlib.util.spec_from_file_location("fit_spring_layout", ROOT / "scripts" / "fit_spring_layout.py")
    fit = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(fit)
    refs = [fit.chain_frequencies(*fit.midpoint_layout(fit.N_REFERENCE), **c) for c in fit.BOUNDARY_CASES]
    for n, worst in ((4, 0.0058), (5, 0.0025), (8, 0.0017)):
        pos, factors = FITTED[n]
        pitch = fit.LENGTH / n
        err = fit.layout_errors(np.asarray(pos) * pitch, np.asarray(factors) * fit.EI / pitch, n, refs)
        assert np.max(np.abs(err)) < worst + 1e-4
        uniform = fit.layout_errors(*fit.midpoint_layout(n), n, refs)
        assert np.max(np.abs(uniform)) > 5 * worst


def test_mjx_plant_writes_the_same_fitted_model_as_the_xml():
    # The MJX plant rebuilds its model arrays from params on every call; with
    # the fitted layout they must equal what the MJCF (and so C MuJoCo) holds.
    from flexjax.plants.mjx_arm import ArmPlant

    spec, prm = P.sasaki_two_link(segments=4, spring_layout="fitted")
    plant = ArmPlant(spec, prm)
    traced = plant.model(prm)
    for field in ("body_mass", "body_inertia", "body_ipos", "body_pos", "jnt_stiffness", "dof_damping", "site_pos"):
        np.testing.assert_allclose(np.asarray(getattr(traced, field)), getattr(plant.mj_model, field),
                                   rtol=1e-6, atol=1e-9, err_msg=field)


def test_reach_env_and_its_eval_twin_carry_the_layout():
    from flexjax.rl.evaluate import make_eval_env
    from flexjax.rl.train import TrainJobConfig, make_env, policy_meta

    job = TrainJobConfig.from_dict(dict(segments=2, spring_layout="fitted"))
    env = make_env(job)
    assert env.plant.spec.spring_layout == "fitted"
    meta = policy_meta(job, env, steps=0)
    assert make_eval_env(meta).plant.spec == env.plant.spec
    with pytest.raises(ValueError, match="spring_layout"):
        TrainJobConfig.from_dict(dict(segments=9, spring_layout="fitted"))


def test_calibrated_preset_keeps_the_published_modes_with_the_fitted_layout():
    # The calibration (3 / 10 / 20 Hz, 10 s decay) was identified with the
    # uniform layout; those modes are set by the drives, so they survive the
    # change of spring layout.
    from flexjax.fit import identify as I
    from flexjax.model.modes import arm_modes, linearise

    spec, prm = P.sasaki_two_link(segments=4, calibrated=True, spring_layout="fitted")
    modes = arm_modes(spec, prm, linearise(spec, prm))
    idx = np.asarray(I.select_modes(modes))
    np.testing.assert_allclose(np.asarray(modes["freq_hz"])[idx], [3.0, 10.0, 20.0], rtol=0.01)
    assert abs(float(np.asarray(modes["decay_s"])[idx[0]]) - 10.0) < 0.5
