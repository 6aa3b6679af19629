"""Export a policy file (:func:`flexjax.rl.export.export_policy`'s ``.npz``) to ONNX.

The graph computes exactly what :class:`flexjax.rl.export.NumpyPolicy` computes, in float32:
observation normalisation and clipping, the MLP, the action transform (``clip``, ``tanh`` or
``expected_clip``, the last with ONNX's ``Erf``) and the final clip to the action box. Input
``obs`` [B, obs_size], output ``action`` [B, action_size]. Needs the ``onnx`` extra
(``pip install 'flexjax[onnx]'``); onnxruntime runs it.
"""

from __future__ import annotations

import math
import os

import numpy as np

from flexjax.rl.export import NumpyPolicy

OPSET = 17


def _onnx():
    try:
        import onnx
        from onnx import helper, numpy_helper
    except ImportError as exc:  # pragma: no cover - the extra is installed in the tested set
        raise ValueError("format: onnx export needs the onnx package (pip install 'flexjax[onnx]')") from exc
    return onnx, helper, numpy_helper


def policy_to_onnx(policy: NumpyPolicy):
    """The ``onnx.ModelProto`` of a loaded policy."""
    onnx, helper, numpy_helper = _onnx()
    nodes, inits = [], []

    def const(name, value):
        inits.append(numpy_helper.from_array(np.asarray(value, np.float32), name))
        return name

    def node(op, inputs, name, **attrs):
        nodes.append(helper.make_node(op, inputs, [name], name=name, **attrs))
        return name

    x = node("Sub", ["obs", const("obs_mean", policy.obs_mean)], "centred")
    x = node("Div", [x, const("obs_std", policy.obs_std)], "normalised")
    if math.isfinite(policy.obs_clip):
        x = node("Clip", [x, const("obs_lo", -policy.obs_clip), const("obs_hi", policy.obs_clip)], "obs_clipped")
    for i, (w, b) in enumerate(policy.layers):
        x = node("MatMul", [x, const(f"w{i}", w)], f"matmul{i}")
        x = node("Add", [x, const(f"b{i}", b)], f"dense{i}")
        if i == len(policy.layers) - 1:
            break
        if policy.activation == "relu":
            x = node("Relu", [x], f"act{i}")
        elif policy.activation == "tanh":
            x = node("Tanh", [x], f"act{i}")
        elif policy.activation in ("swish", "silu"):
            x = node("Mul", [x, node("Sigmoid", [x], f"sigmoid{i}")], f"act{i}")
        elif policy.activation == "elu":
            x = node("Elu", [x], f"act{i}", alpha=1.0)
        else:  # NumpyPolicy validates the name; a new one must be added here too
            raise ValueError(f"activation: {policy.activation!r} has no ONNX form")
    inits.append(numpy_helper.from_array(np.array([0], np.int64), "slice_start"))
    inits.append(numpy_helper.from_array(np.array([policy.action_size], np.int64), "slice_end"))
    inits.append(numpy_helper.from_array(np.array([-1], np.int64), "slice_axis"))
    x = node("Slice", [x, "slice_start", "slice_end", "slice_axis"], "head")
    if policy.action_transform == "tanh":
        x = node("Tanh", [x], "squashed")
    elif policy.action_transform == "expected_clip":
        x = _expected_clip(node, const, x, np.exp(policy.log_std))
    x = node("Max", [x, const("action_low", policy.action_low)], "above_low")
    node("Min", [x, const("action_high", policy.action_high)], "action")
    graph = helper.make_graph(
        nodes, "flexjax_policy",
        [helper.make_tensor_value_info("obs", onnx.TensorProto.FLOAT, ["batch", policy.obs_size])],
        [helper.make_tensor_value_info("action", onnx.TensorProto.FLOAT, ["batch", policy.action_size])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="flexjax")
    model.doc_string = "flexjax policy; metadata: " + str(policy.meta)
    onnx.checker.check_model(model)
    return model


def _expected_clip(node, const, mean, std):
    """E[clip(mean + std noise, -1, 1)] (:func:`flexjax.rl.export.expected_clip`) as ONNX nodes."""
    s = const("ec_std", std)
    a = node("Div", [node("Sub", [const("ec_m1", -1.0), mean], "ec_a_num"), s], "ec_a")
    b = node("Div", [node("Sub", [const("ec_p1", 1.0), mean], "ec_b_num"), s], "ec_b")
    r2 = const("ec_sqrt2", math.sqrt(2.0))
    half, one = const("ec_half", 0.5), const("ec_one", 1.0)

    def cdf(z, tag):
        erf = node("Erf", [node("Div", [z, r2], f"ec_{tag}_s")], f"ec_{tag}_e")
        return node("Mul", [half, node("Add", [one, erf], f"ec_{tag}_1")], f"ec_{tag}_cdf")

    def pdf(z, tag):
        sq = node("Mul", [z, z], f"ec_{tag}_sq")
        ex = node("Exp", [node("Mul", [const(f"ec_{tag}_mh", -0.5), sq], f"ec_{tag}_x")], f"ec_{tag}_ex")
        return node("Mul", [ex, const(f"ec_{tag}_k", 1.0 / math.sqrt(2.0 * math.pi))], f"ec_{tag}_pdf")

    lo, hi = cdf(a, "a"), cdf(b, "b")
    body = node("Mul", [mean, node("Sub", [hi, lo], "ec_mass")], "ec_body")
    tails = node("Mul", [s, node("Sub", [pdf(a, "a"), pdf(b, "b")], "ec_dpdf")], "ec_tails")
    return node("Add", [node("Sub", [node("Add", [body, tails], "ec_bt"), lo], "ec_lo"),
                        node("Sub", [one, hi], "ec_upper")], "ec_expected")


def export_onnx(npz_path: str | os.PathLike, onnx_path: str | os.PathLike) -> str:
    """Write the ONNX form of the policy file ``npz_path`` to ``onnx_path`` (atomically); returns it."""
    from flexjax._util.io import atomic_write

    model = policy_to_onnx(NumpyPolicy(npz_path))
    data = model.SerializeToString()
    atomic_write(onnx_path, lambda f: f.write(data))
    return os.fspath(onnx_path)


__all__ = ["policy_to_onnx", "export_onnx", "OPSET"]
