# Sourced by setup.sh, setup_corl.sh and setup_jaxcql.sh: what their venvs share.
# Each caller sets `python` (the interpreter) before calling these.

cpu_index="https://download.pytorch.org/whl/cpu"

# True when PyTorch's CPU-only wheel index answers.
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

# torch_requirements SCRIPT CPU_REQ PYPI_REQ: sets `req` from STRIDE_PEERS_TORCH
# (cpu: CPU_REQ, fail if its index is unreachable; pypi: PYPI_REQ; auto, the
# default: CPU_REQ where the CPU index answers, else PYPI_REQ with a warning).
torch_requirements() {
    local script="$1" cpu_req="$2" pypi_req="$3"
    case "${STRIDE_PEERS_TORCH:-auto}" in
        cpu) req="$cpu_req" ;;
        pypi) req="$pypi_req" ;;
        auto)
            if cpu_index_reachable; then
                req="$cpu_req"
            else
                req="$pypi_req"
                echo "$script: $cpu_index is not reachable;" \
                    "falling back to PyPI's torch (CUDA build, ~3 GB download)." \
                    "Set STRIDE_PEERS_TORCH=cpu to refuse the fallback." >&2
            fi
            ;;
        *) echo "$script: STRIDE_PEERS_TORCH must be auto, cpu or pypi" >&2; exit 2 ;;
    esac
}

# ensure_venv SCRIPT VENV: creates VENV with `python` unless it exists.
ensure_venv() {
    if [ ! -x "$2/bin/python" ]; then
        echo "$1: creating $2 with $("$python" --version 2>&1)"
        "$python" -m venv "$2"
    fi
}

# venv_current VENV STAMP WANT IMPORTS: true when STAMP records WANT (which
# requirement files, by content, were installed) and IMPORTS still work.
venv_current() {
    [ -f "$2" ] && [ "$(cat "$2")" = "$3" ] && "$1/bin/python" -c "$4" >/dev/null 2>&1
}

# smoke_update SCRIPT VENV SOURCE_VAR HARNESS WHAT: where the environment variable
# SOURCE_VAR names a source checkout, one update of WHAT through HARNESS (a check
# that the venv runs the peer's code, not a timing).
smoke_update() {
    local dir="${!3:-}"
    [ -n "$dir" ] || return 0
    echo "$1: one $5 update from $3=$dir"
    "$2/bin/python" "$here/$4" --seconds 0.01 --windows 1 --warmup 1 --sizes 8 --threads 1 \
        2>/dev/null | grep -v '^{'
}
