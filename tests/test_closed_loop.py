"""flexjax.control.closed_loop: the closed loop against the same loop stepped by hand, with the
controller's states and the final plant state it can return."""

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.control.closed_loop import closed_loop
from flexjax.control.servo import ServoConfig, pid_servo, servo_params
from flexjax.plants.modal import ModalBeamPlant


def test_closed_loop_equals_the_loop_stepped_by_hand_with_states_and_final_state():
    plant = ModalBeamPlant()
    prm = plant.default_params()
    servo = pid_servo(ServoConfig(dt=plant.control_dt, n_joints=1, antiwindup="none", q_key="hub_angle",
                                  qd_key="hub_rate"))
    sp = servo_params(2.0, 1.0, 0.1)
    refs = jnp.full((40, 1), 0.1)
    final, ys, us, cs = jax.jit(lambda r: closed_loop(plant, prm, servo, sp, plant.init(prm, None), r,
                                                      controller_states=True, final_state=True))(refs)
    ys_plain, us_plain = jax.jit(lambda r: closed_loop(plant, prm, servo, sp, plant.init(prm, None), r))(refs)
    ps, c = plant.init(prm, None), servo.init(sp)
    for k in range(len(refs)):
        y = plant.observe(prm, ps)
        np.testing.assert_allclose(np.asarray(cs[k]), np.asarray(c), rtol=1e-12, atol=1e-15)  # state before step k
        np.testing.assert_allclose(np.asarray(ys["hub_angle"][k]), np.asarray(y["hub_angle"]), rtol=1e-12, atol=1e-15)
        u, c = servo.apply(sp, c, y, refs[k])
        np.testing.assert_allclose(np.asarray(us[k]), np.asarray(u), rtol=1e-12, atol=1e-15)
        ps = plant.step(prm, ps, u)
    np.testing.assert_allclose(np.asarray(final.x), np.asarray(ps.x), rtol=1e-12, atol=1e-15)
    assert float(np.abs(np.asarray(final.x)).max()) > 0  # the servo moved the beam
    np.testing.assert_array_equal(np.asarray(us_plain), np.asarray(us))
    np.testing.assert_array_equal(np.asarray(ys_plain["tip"]), np.asarray(ys["tip"]))
