"""What a door-open experiment's runs measured beyond the score: final mean Q per δt
and TD loss per method (from learner-metrics.jsonl), evaluation return at the final
and the first version per δt (eval-*.jsonl), and the behaviour data's returns: the
numbers behind the verdict in docs/RESULTS.md.

    python3 deploy/python/door_open_diagnostics.py experiments/door-open
"""

import collections
import glob
import json
import os
import sys

root = sys.argv[1] if len(sys.argv) > 1 else "experiments/door-open"


def lines(path, kind):
    with open(path) as f:
        return [d for d in map(json.loads, filter(str.strip, f)) if d.get("kind") == kind]


q, td, ret = collections.defaultdict(list), collections.defaultdict(list), collections.defaultdict(list)
for unit in sorted(glob.glob(os.path.join(root, "runs", "*"))):
    method = os.path.basename(unit).split("-s")[0]
    record = json.load(open(os.path.join(unit, "unit.json")))
    last = lines(os.path.join(unit, "learner-metrics.jsonl"), "train")[-1]
    for dt, value in last["mean_q_per_dt"].items():
        q[(method, dt)].append(value)
    td[method].append(sum(last["td_loss"]) / 2)
    for path in glob.glob(os.path.join(unit, "eval-*.jsonl")):
        dt = os.path.basename(path)[5:-6]
        episodes = lines(path, "episode")
        mean = lambda step: sum(e["return"] for e in episodes if e["policy_step"] == step) / max(  # noqa: E731
            1, sum(e["policy_step"] == step for e in episodes)
        )
        ret[(method, dt)].append((round(mean(record["updates"])), round(mean(0))))
for key in sorted(q):
    print(f"mean Q at the end, {key[0]} δt {key[1]}: {sum(q[key]) / len(q[key]):.1f}")
for method in sorted(td):
    print(f"TD loss at the end, {method}: {sum(td[method]) / len(td[method]):.2f}")
for key in sorted(ret):
    print(f"eval return (final, version 0) per seed, {key[0]} δt {key[1]}: {ret[key]}")
for path in sorted(glob.glob(os.path.join(root, "dataset", "behaviour-*.jsonl"))):
    episodes = lines(path, "episode")
    print(f"behaviour δt {episodes[0]['dt']}: mean return {sum(e['return'] for e in episodes) / len(episodes):.0f}")
