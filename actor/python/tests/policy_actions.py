"""Deterministic actions of a safetensors policy in numpy (stride_actor.policy) for
the observations in a JSON file: {"obs": [[...]], "dt": δt}. Prints {"action": [[...]]}."""

import json
import sys

from stride_actor.policy import TanhGaussianPolicy

spec = json.load(open(sys.argv[2]))
policy = TanhGaussianPolicy.from_file(sys.argv[1])
print(json.dumps({"action": policy.act(spec["obs"], spec["dt"], True).tolist()}))
