"""A larger physics-step margin: fewer substeps, a small first-order error (flexjax.model.step_accuracy).

The reference is C MuJoCo itself at a fine step; the servo is MuJoCo's own position
actuator, so nothing of flexjax's JAX code is in these numbers.
"""

import numpy as np
import pytest

from flexjax.plants.arm_config import ArmConfig
from flexjax.bench import BenchConfig
from flexjax.bench.sections.mujoco import c_model
from flexjax.model.params import sasaki_two_link
from flexjax.model.step_accuracy import servo_step_trajectory, step_margin_errors


@pytest.fixture(scope="module")
def fitted4():
    return sasaki_two_link(segments=4, spring_layout="fitted")


def test_error_shrinks_with_the_step_first_order_and_stays_sub_millimetre(fitted4):
    spec, prm = fitted4
    res = step_margin_errors(spec, prm, margins=(0.25, 0.5, 0.85), duration=0.5, n_targets=1)
    rows = {r["margin"]: r for r in res["rows"]}
    assert [rows[m]["substeps"] for m in (0.25, 0.5, 0.85)] == [33, 17, 10]
    assert res["reference_substeps"] == 65
    tip = np.array([rows[m]["tip_max_m"] for m in (0.25, 0.5, 0.85)])
    moment = np.array([rows[m]["moment_rel_rms"] for m in (0.25, 0.5, 0.85)])
    assert np.all(np.diff(tip) > 0) and np.all(np.diff(moment) > 0)
    # Euler is first order: the error against dt_ref goes like (dt - dt_ref), so 33 -> 10 substeps
    # (dt x 3.3, dt - dt_ref x 7.6) grows it by several times, not by orders of magnitude
    dt = np.array([rows[m]["physics_dt"] for m in (0.25, 0.85)]) - 0.002 / 65
    growth = tip[2] / tip[0]
    assert 0.4 * dt[1] / dt[0] < growth < 2.0 * dt[1] / dt[0]
    assert tip[2] < 1e-3 and moment[2] < 0.01  # the claim in docs/design.md, "the step margin"


def test_the_servo_step_moves_the_arm_and_a_diverging_step_is_reported(fitted4):
    spec, prm = fitted4
    run = servo_step_trajectory(spec, prm, 0.5, [0.3, -0.2, 0.1], 0.2)
    assert run["tip"].shape == (100, 3) and run["moment"].shape == (100, 2, 3)
    assert np.linalg.norm(run["tip"][-1] - run["tip"][0]) > 0.05  # the servo moved it
    with pytest.raises(ValueError, match="margin: must be in"):
        step_margin_errors(spec, prm, margins=(0.95,))


def test_bench_margin_sets_the_c_model_step(fitted4):
    _, _, choice, m = c_model(4, "hinge2", spring_layout="fitted", margin=0.7)
    assert choice.substeps == 12 and m.opt.timestep == pytest.approx(0.002 / 12)
    from flexjax.model.timestep import DEFAULT_MARGIN

    assert BenchConfig().arm.margin == DEFAULT_MARGIN
    with pytest.raises(ValueError, match="step_margins: must be in"):
        BenchConfig(step_margins=(0.5, 1.2))
    with pytest.raises(ValueError, match="margin: must be in"):
        BenchConfig(arm=ArmConfig(margin=0.0))
