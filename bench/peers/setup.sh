#!/usr/bin/env bash
# Creates bench/peers/.venv and installs the pinned peer-benchmark packages
# (d3rlpy 2.8.1 + torch 2.6.0). Idempotent: a second run with unchanged
# requirement files only checks the imports and exits.
#
# Which torch wheel:
#   STRIDE_PEERS_TORCH=cpu   requirements.txt (CPU-only wheel from
#                            download.pytorch.org/whl/cpu), fail if unreachable
#   STRIDE_PEERS_TORCH=pypi  requirements-pypi-torch.txt (PyPI's CUDA build,
#                            ~3 GB download; runs on CPU all the same)
#   STRIDE_PEERS_TORCH=auto  (default) cpu if the CPU index answers, else pypi
# PYTHON selects the interpreter (default python3; needs 3.9-3.13).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"
python="${PYTHON:-python3}"
mode="${STRIDE_PEERS_TORCH:-auto}"
cpu_index="https://download.pytorch.org/whl/cpu"

cpu_index_reachable() {
    "$python" - "$cpu_index/torch/" <<'PY'
import sys, urllib.request
try:
    with urllib.request.urlopen(sys.argv[1], timeout=15) as r:
        sys.exit(0 if r.status == 200 else 1)
except Exception:
    sys.exit(1)
PY
}

case "$mode" in
    cpu) req="requirements.txt" ;;
    pypi) req="requirements-pypi-torch.txt" ;;
    auto)
        if cpu_index_reachable; then
            req="requirements.txt"
        else
            req="requirements-pypi-torch.txt"
            echo "setup.sh: $cpu_index is not reachable;" \
                "falling back to PyPI's torch (CUDA build, ~3 GB download)." \
                "Set STRIDE_PEERS_TORCH=cpu to refuse the fallback." >&2
        fi
        ;;
    *) echo "setup.sh: STRIDE_PEERS_TORCH must be auto, cpu or pypi" >&2; exit 2 ;;
esac

if [ ! -x "$venv/bin/python" ]; then
    echo "setup.sh: creating $venv with $("$python" --version 2>&1)"
    "$python" -m venv "$venv"
fi

# The stamp records which requirement files (by content) were installed.
stamp="$venv/.stride-peers-installed"
want="$req $(cat "$here/$req" "$here/requirements-common.txt" | sha256sum | cut -d' ' -f1)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] \
    && "$venv/bin/python" -c "import d3rlpy, torch" >/dev/null 2>&1; then
    echo "setup.sh: $venv is up to date ($req)"
    exit 0
fi

echo "setup.sh: installing $req into $venv"
# --no-cache-dir: the CUDA fallback would otherwise leave ~3 GB of wheels in
# ~/.cache/pip on top of the venv.
(cd "$here" && "$venv/bin/python" -m pip install --no-cache-dir \
    --disable-pip-version-check -r "$req")
"$venv/bin/python" -m pip check
"$venv/bin/python" -c "import d3rlpy, torch; print('setup.sh: d3rlpy', d3rlpy.__version__, 'torch', torch.__version__)"
echo "$want" > "$stamp"
echo "setup.sh: done ($(du -sh "$venv" | cut -f1) in $venv)"
