"""Physics matmuls at full float32 precision (flexjax/_util/precision.py).

A GPU's default TF32 products make the segment arm blow up; these tests check
that every plant pins its products to "highest", and that the CPU emulation of
TF32 used to show the failure rounds as the hardware does.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tf32
from flexjax._util import precision
from flexjax.model.params import abduljabbar_one_link
from flexjax.plants.flexjoint import FlexJointPlant
from flexjax.plants.mjx_arm import ArmPlant
from flexjax.plants.modal import ModalBeamPlant
from flexjax.plants.rayleigh import RayleighChordPlant

HIGHEST = (jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)


def _dot_precisions(jaxpr) -> list:
    """precision of every dot_general in a (closed) jaxpr, sub-jaxprs (scan, cond, jit) included."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            found.append(eqn.params["precision"])
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                if hasattr(sub, "eqns") or hasattr(getattr(sub, "jaxpr", None), "eqns"):
                    found += _dot_precisions(sub)
    return found


def _float32(tree):
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), tree)


def _plants():
    spec, prm = abduljabbar_one_link(segments=1)  # the smallest MJX arm: tracing it is the cost here
    yield "mjx_arm", ArmPlant(spec, prm, action_mode="target", dynamics="mjx"), _float32(prm)
    for name, plant in (("modal", ModalBeamPlant()), ("rayleigh", RayleighChordPlant(n_links=1)),
                        ("flexjoint", FlexJointPlant())):
        yield name, plant, _float32(plant.default_params())


@pytest.mark.parametrize("method", ["step", "observe", "step_under_grad"])
def test_every_plant_traces_its_products_at_full_precision(method):
    for name, plant, params in _plants():
        if method == "step_under_grad" and name == "mjx_arm":
            continue  # JAX's transposes keep the primal's precision: the analytic plants show it, cheaply
        state = plant.init(params, jax.random.PRNGKey(0))
        action = jnp.zeros(plant.action_size, jnp.float32)
        if method == "step":
            jaxpr = jax.make_jaxpr(plant.step)(params, state, action)
        elif method == "observe":
            jaxpr = jax.make_jaxpr(plant.observe)(params, state)
        else:  # the backward pass: transposed products must keep the precision
            def loss(a):
                s = plant.step(params, state, a)
                return sum(jnp.sum(x) for x in jax.tree_util.tree_leaves(plant.observe(params, s))
                           if jnp.issubdtype(x.dtype, jnp.floating))
            jaxpr = jax.make_jaxpr(jax.grad(loss))(action)
        found = _dot_precisions(jaxpr)
        # flexjoint.observe reads states out by indexing: no products there
        assert found or (name, method) == ("flexjoint", "observe"), f"{name}.{method}: no products traced"
        bad = [p for p in found if p != HIGHEST]
        assert not bad, f"{name}.{method}: {len(bad)} of {len(found)} products at precision {bad[0]}"


def test_emulated_tf32_rounds_default_products_to_ten_mantissa_bits():
    x = np.array([1.0 + 2.0 ** -12, 1.0 + 2.0 ** -10, 3.0 + 2.0 ** -9, -(1.0 + 3 * 2.0 ** -12)], np.float32)
    one = np.ones((1, 1), np.float32)

    def product(a, **kw):  # a [4] as a [4, 1] x [1, 1] matrix product: one dot_general
        return jnp.matmul(a[:, None], one, **kw)[:, 0]

    with tf32.emulated_tf32():
        rounded = np.asarray(jax.jit(product)(x))
        exact = np.asarray(jax.jit(lambda a: product(a, precision="highest"))(x))
        with jax.default_matmul_precision("highest"):
            exact_ctx = np.asarray(jax.jit(product)(x))
    # independent reference: numpy rounding of the mantissa to 10 bits (2^-10 steps on [1, 2))
    mantissa, exponent = np.frexp(x.astype(np.float64))
    reference = np.ldexp(np.floor(mantissa * 2 ** 11 + 0.5) / 2 ** 11, exponent)
    np.testing.assert_array_equal(rounded, reference.astype(np.float32))
    # 2^-12 is below TF32's resolution on [1, 2), 2^-10 is its step; 3 * 2^-12 rounds up to one step
    assert rounded[0] == 1.0 and rounded[1] == x[1] and rounded[3] == -(1.0 + 2.0 ** -10)
    np.testing.assert_array_equal(exact, x)
    np.testing.assert_array_equal(exact_ctx, x)
    after = np.asarray(jax.jit(product)(x))  # the patch and its cached traces are gone
    np.testing.assert_array_equal(after, x)


def test_matmul_precision_is_a_static_field_of_the_plant():
    """None gives JAX's default products back for one plant, with no process-wide state changed."""
    plant, default = ModalBeamPlant(matmul_precision=None), ModalBeamPlant()
    params = _float32(plant.default_params())
    state = plant.init(params, jax.random.PRNGKey(0))
    action = jnp.zeros(plant.action_size, jnp.float32)
    loose = _dot_precisions(jax.make_jaxpr(plant.step)(params, state, action))
    assert any(p != HIGHEST for p in loose)  # some of JAX's own routines set theirs
    assert all(p == HIGHEST for p in _dot_precisions(jax.make_jaxpr(default.step)(params, state, action)))
    assert precision.PHYSICS_MATMUL_PRECISION == "highest"
    with pytest.raises(ValueError, match="matmul_precision"):
        ModalBeamPlant(matmul_precision="tf32")
