#!/usr/bin/env bash
# Creates bench/peers/.venv-corl for corl_cql.py (CORL's ContinuousCQL on torch 2.6.0, gym
# 0.26.2, pyrallis 0.3.1, wandb 0.32.0) from pinned requirement files. Idempotent: a second
# run with unchanged requirement files only checks the imports and exits. Delete .venv-corl to
# start over.
#
# CORL itself is not a package: clone it at the pinned commit and point CORL_DIR (or
# corl_cql.py --corl-dir) at the checkout (bench/peers/README.md, "CORL"). With CORL_DIR set,
# this script also runs one update of CORL's CQL through corl_cql.py.
#
# Which torch wheel, as setup.sh:
#   STRIDE_PEERS_TORCH=cpu   requirements-corl.txt (CPU-only wheel from
#                            download.pytorch.org/whl/cpu), fail if unreachable
#   STRIDE_PEERS_TORCH=pypi  requirements-corl-pypi-torch.txt (PyPI's CUDA build,
#                            ~3 GB download; runs on CPU all the same)
#   STRIDE_PEERS_TORCH=auto  (default) cpu if the CPU index answers, else pypi
# PYTHON selects the interpreter (default python3; needs 3.11-3.13, numpy 2.4's range).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv-corl"
python="${PYTHON:-python3}"
# shellcheck source=setup_common.sh
source "$here/setup_common.sh"
torch_requirements setup_corl.sh requirements-corl.txt requirements-corl-pypi-torch.txt

ensure_venv setup_corl.sh "$venv"


# The stamp records which requirement files (by content) were installed.
stamp="$venv/.stride-peers-installed"
want="$req $(cat "$here/$req" "$here/requirements-corl-common.txt" | sha256sum | cut -d' ' -f1)"
imports="import torch, numpy, gym, pyrallis, wandb"
if venv_current "$venv" "$stamp" "$want" "$imports"; then
    echo "setup_corl.sh: $venv is up to date ($req)"
    smoke_update setup_corl.sh "$venv" CORL_DIR corl_cql.py "CORL CQL"
    exit 0
fi

echo "setup_corl.sh: installing $req into $venv"
# --no-cache-dir: the CUDA fallback would otherwise leave ~3 GB of wheels in ~/.cache/pip.
(cd "$here" && "$venv/bin/python" -m pip install --no-cache-dir --disable-pip-version-check -r "$req")
"$venv/bin/python" -m pip check
"$venv/bin/python" - <<'PY'
import importlib.metadata, importlib.util

import gym, numpy, pyrallis, torch, wandb

print("setup_corl.sh:", ", ".join(f"{name} {importlib.metadata.version(name)}"
                                  for name in ("torch", "numpy", "gym", "pyrallis", "wandb")))
# d4rl stays out on purpose (it needs mujoco-py and MuJoCo 2.1 binaries); corl_cql.py stubs it.
assert importlib.util.find_spec("d4rl") is None, "d4rl is installed: corl_cql.py would import the real one"
PY
echo "$want" > "$stamp"
smoke_update setup_corl.sh "$venv" CORL_DIR corl_cql.py "CORL CQL"
echo "setup_corl.sh: done ($(du -sh "$venv" | cut -f1) in $venv)"
