"""The policy of any published version as an ONNX model, for deployment where
neither stride nor numpy runs (as d3rlpy's ``save_policy``): the deterministic action
``action_scale · tanh(mean)`` of the safetensors policy.

Inputs: ``obs`` ``[batch, obs_dim]`` float32, and for a δt-conditioned policy ``dt``
``[batch, 1]`` float32 in seconds (normalised inside the graph with the training
δts' mean and population std; the graph cannot refuse an unseen δt as ``Act`` does,
so the caller must pass one of ``dt_values``, stored in the model's metadata).
Output: ``action`` ``[batch, act_dim]``. Opset 17; ops MatMul, Add, Relu, Slice,
Tanh, Mul, Sub, Div, Concat.

``python -m stride_actor.onnx_export POLICY.safetensors OUT.onnx``; or from a running
learner, ``--learner http://host:port`` takes its latest version (``https://`` with
``--tls-ca``, and ``--token-file`` where the learner requires a token).

Layout
------
- :func:`to_onnx` — the model of a :class:`~stride_actor.policy.TanhGaussianPolicy`.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from .policy import TanhGaussianPolicy

OPSET = 17


def to_onnx(policy: TanhGaussianPolicy) -> onnx.ModelProto:
    """The deterministic policy as an ONNX model (checked by ``onnx.checker``)."""
    inits = []
    nodes = []

    def const(name: str, value) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, dtype=np.float32), name))
        return name

    inputs = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", policy.obs_dim])]
    x = "obs"
    if policy.dt_conditioned:
        inputs.append(helper.make_tensor_value_info("dt", TensorProto.FLOAT, ["batch", 1]))
        nodes.append(helper.make_node("Sub", ["dt", const("dt_mean", [policy.dt_mean])], ["dt_centered"]))
        nodes.append(helper.make_node("Div", ["dt_centered", const("dt_std", [policy.dt_std])], ["dt_feature"]))
        nodes.append(helper.make_node("Concat", ["obs", "dt_feature"], ["net_in"], axis=1))
        x = "net_in"
    last = len(policy.kernels) - 1
    for i, (w, b) in enumerate(zip(policy.kernels, policy.biases, strict=True)):
        nodes.append(helper.make_node("MatMul", [x, const(f"kernel_{i}", w)], [f"mm_{i}"]))
        nodes.append(helper.make_node("Add", [f"mm_{i}", const(f"bias_{i}", b)], [f"lin_{i}"]))
        x = f"lin_{i}"
        if i < last:
            nodes.append(helper.make_node("Relu", [x], [f"relu_{i}"]))
            x = f"relu_{i}"
    inits.append(numpy_helper.from_array(np.array([0], dtype=np.int64), "mean_start"))
    inits.append(numpy_helper.from_array(np.array([policy.act_dim], dtype=np.int64), "mean_end"))
    inits.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "mean_axis"))
    nodes.append(helper.make_node("Slice", [x, "mean_start", "mean_end", "mean_axis"], ["mean"]))
    nodes.append(helper.make_node("Tanh", ["mean"], ["squashed"]))
    nodes.append(helper.make_node("Mul", ["squashed", const("action_scale", [policy.action_scale])], ["action"]))
    graph = helper.make_graph(
        nodes,
        "stride_tanh_gaussian_policy",
        inputs,
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", policy.act_dim])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="stride")
    model.ir_version = 8
    meta = {"format": "stride-tanh-gaussian-v1", "version": str(policy.version), "step": str(policy.step)}
    if policy.dt_values is not None:
        meta["dt_values"] = ",".join(repr(v) for v in policy.dt_values)
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    return model


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m stride_actor.onnx_export", description=__doc__)
    p.add_argument("policy", nargs="?", help="a policy .safetensors file")
    p.add_argument("out", help="the .onnx file to write")
    p.add_argument("--learner", help="take the latest version from this learner (GetPolicy): http(s)://host:port")
    p.add_argument("--tls-ca", help="CA certificate (PEM) for an https:// learner")
    p.add_argument("--token-file", help="bearer token the learner's GetPolicy requires")
    args = p.parse_args(argv)
    if args.learner:
        from .channel import Endpoint, EndpointError
        from .pb.stride.v1 import policy_pb2, policy_pb2_grpc

        try:
            endpoint = Endpoint(args.learner, args.tls_ca)
        except EndpointError as e:
            p.error(str(e))
        token = open(args.token_file).read().strip() if args.token_file else None
        metadata = (("authorization", f"Bearer {token}"),) if token else ()
        with endpoint.channel() as channel:
            stub = policy_pb2_grpc.PolicyServiceStub(channel)
            reply = stub.GetPolicy(policy_pb2.GetPolicyRequest(), metadata=metadata)
        policy = TanhGaussianPolicy(reply.safetensors)
    elif args.policy:
        policy = TanhGaussianPolicy.from_file(args.policy)
    else:
        p.error("give a policy file or --learner")
    onnx.save(to_onnx(policy), args.out)
    print(
        f"wrote {args.out}: version {policy.version}, obs {policy.obs_dim}, act {policy.act_dim}, "
        f"dt input {policy.dt_conditioned}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
