#!/usr/bin/env bash
# Creates bench/peers/.venv and installs the pinned peer-benchmark packages
# (d3rlpy 2.8.1 + torch 2.6.0, and for offline_peers.py metaworld 3.1.1 +
# mujoco 3.3.0 + gymnasium-robotics 1.4.2 + mcap). Idempotent: a second run with unchanged requirement
# files only checks the imports and exits.
#
# d3rlpy is installed last with --no-deps (requirements-nodeps.txt): it pins
# gymnasium==1.0.0 and metaworld 3.1.1 needs gymnasium>=1.1. That one
# `pip check` complaint is expected; any other fails the setup.
#
# Which torch wheel:
#   STRIDE_PEERS_TORCH=cpu   requirements.txt (CPU-only wheel from
#                            download.pytorch.org/whl/cpu), fail if unreachable
#   STRIDE_PEERS_TORCH=pypi  requirements-pypi-torch.txt (PyPI's CUDA build,
#                            ~3 GB download; runs on CPU all the same)
#   STRIDE_PEERS_TORCH=auto  (default) cpu if the CPU index answers, else pypi
# PYTHON selects the interpreter (default python3; needs 3.9-3.13).
# Safe to run from parallel tests (tests/tests/peers_package.rs): one at a time (flock).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"
python="${PYTHON:-python3}"
exec 9>"$here/.venv.lock"
flock 9
# shellcheck source=setup_common.sh
source "$here/setup_common.sh"
torch_requirements setup.sh requirements.txt requirements-pypi-torch.txt

ensure_venv setup.sh "$venv"

# The stamp records which requirement files (by content) were installed.
stamp="$venv/.stride-peers-installed"
want="$req $(cat "$here/$req" "$here/requirements-common.txt" "$here/requirements-nodeps.txt" \
    "$here/requirements-dev.txt" | sha256sum | cut -d' ' -f1)"
imports="import d3rlpy, torch, metaworld, mujoco, mcap, gymnasium_robotics"
if venv_current "$venv" "$stamp" "$want" "$imports"; then
    echo "setup.sh: $venv is up to date ($req)"
    exit 0
fi

echo "setup.sh: installing $req into $venv"
# --no-cache-dir: the CUDA fallback would otherwise leave ~3 GB of wheels in
# ~/.cache/pip on top of the venv.
(cd "$here" && "$venv/bin/python" -m pip install --no-cache-dir \
    --disable-pip-version-check -r "$req" -r requirements-dev.txt)
(cd "$here" && "$venv/bin/python" -m pip install --no-cache-dir \
    --disable-pip-version-check --no-deps -r requirements-nodeps.txt)
# The one inconsistency we accept (see requirements-nodeps.txt).
expected="d3rlpy 2.8.1 has requirement gymnasium==1.0.0, but you have gymnasium 1.4.0."
problems="$("$venv/bin/python" -m pip check 2>&1 | grep -vxF "$expected" || true)"
if [ -n "$problems" ] && [ "$problems" != "No broken requirements found." ]; then
    echo "setup.sh: pip check found more than the expected d3rlpy/gymnasium pin:" >&2
    echo "$problems" >&2
    exit 1
fi
"$venv/bin/python" - <<'PY'
import d3rlpy, gymnasium, mcap, metaworld, mujoco, numpy as np, torch
from d3rlpy.algos import BCConfig, CQLConfig
from d3rlpy.dataset import TransitionMiniBatch

print("setup.sh: d3rlpy", d3rlpy.__version__, "torch", torch.__version__, "gymnasium", gymnasium.__version__,
      "mujoco", mujoco.__version__, "mcap", mcap.__version__)
# One CQL and one BC update on random door-open-shaped data, with the pinned gymnasium.
rng = np.random.default_rng(0)
b = 8
obs = rng.uniform(-1, 1, (b, 39)).astype(np.float32)
act = rng.uniform(-0.9, 0.9, (b, 4)).astype(np.float32)
mb = TransitionMiniBatch(
    observations=obs, actions=act, rewards=np.zeros((b, 1), np.float32), next_observations=obs,
    next_actions=act, terminals=np.zeros((b, 1), np.float32), intervals=np.ones((b, 1), np.float32),
    transitions=[],
)
for config in (CQLConfig(batch_size=b), BCConfig(batch_size=b)):
    algo = config.create(device="cpu:0")
    algo.create_impl((39,), 4)
    losses = algo.update(mb)
    assert all(np.isfinite(v) for v in losses.values()), losses
# Door-open through metaworld, as stride's Python actors build it.
mt1 = metaworld.MT1("door-open-v3", seed=0)
env = mt1.train_classes["door-open-v3"]()
env.set_task(mt1.train_tasks[0])
env.reset()
obs, reward, *_ = env.step(np.zeros(4, np.float32))
assert obs.shape == (39,) and np.isfinite(reward)
# FrankaKitchen through gymnasium-robotics, as stride's Python actors build it.
import gymnasium_robotics
gymnasium.register_envs(gymnasium_robotics)
kitchen = gymnasium.make("FrankaKitchen-v1", tasks_to_complete=["microwave"])
obs, _ = kitchen.reset(seed=0)
assert obs["observation"].shape == (59,)
print("setup.sh: CQL and BC updates, a door-open-v3 step and a FrankaKitchen reset work")
PY
echo "$want" > "$stamp"
echo "setup.sh: done ($(du -sh "$venv" | cut -f1) in $venv)"
