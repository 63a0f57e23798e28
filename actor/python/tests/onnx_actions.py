"""Exports a safetensors policy to ONNX (stride_actor.onnx_export) and prints the
actions onnxruntime gives for the observations in a JSON file {"obs", "dt"}:
{"action": [[...]]}."""

import json
import sys
import tempfile

import numpy as np
import onnxruntime as ort

from stride_actor.onnx_export import main as export

spec = json.load(open(sys.argv[2]))
with tempfile.NamedTemporaryFile(suffix=".onnx") as f:
    export([sys.argv[1], f.name])
    session = ort.InferenceSession(f.name, providers=["CPUExecutionProvider"])
    obs = np.asarray(spec["obs"], dtype=np.float32)
    feeds = {"obs": obs}
    if any(i.name == "dt" for i in session.get_inputs()):
        feeds["dt"] = np.full((obs.shape[0], 1), spec["dt"], dtype=np.float32)
    (action,) = session.run(["action"], feeds)
print(json.dumps({"action": action.tolist()}))
