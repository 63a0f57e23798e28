"""Deterministic actions of a safetensors policy through the actors' Rust forward pass
(``stride_actor._native.LearnedPolicy``, the Python binding) for the observations in
a JSON file: {"obs": [[...]], "dt": δt}. Prints {"action": [[...]]}."""

import json
import sys

import numpy as np

from stride_actor._native import LearnedPolicy

with open(sys.argv[2]) as f:
    spec = json.load(f)
policy = LearnedPolicy.file(sys.argv[1])
assert policy.begin_episode() and policy.latest_version is not None
rows = [policy.act(np.asarray(obs, dtype=np.float32), spec["dt"], True) for obs in spec["obs"]]
print(json.dumps({"action": rows}))
