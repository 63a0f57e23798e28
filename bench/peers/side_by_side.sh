#!/usr/bin/env bash
# stride's learner and the peers' CQL on the same shapes, alternately, in one window on this
# machine: stride (bf16 where the CPU has it, then f32), d3rlpy (2 threads, then 1), CORL and
# JaxCQL (2 threads, then 1) where they are set up, stride again in both precisions.
#
#   bash bench/peers/setup.sh                     # once: the pinned venv
#   cargo build -p stride-deploy                  # once: the binary (the dev profile, as the README)
#   bash bench/peers/side_by_side.sh [seconds]    # default 5 s per figure
#
# Optional peers (bench/peers/README.md): CORL runs when bench/peers/.venv-corl exists
# (setup_corl.sh) and CORL_DIR points at a CORL checkout, JaxCQL when .venv-jaxcql exists
# (setup_jaxcql.sh) and JAXCQL_DIR points at a JaxCQL checkout; otherwise one line says how
# to set it up and the run goes on. A peer that fails is reported and the run goes on; the
# exit status is then 1.
#
# STRIDE_BIN picks another stride binary (e.g. target/release/stride).
# Prints each tool's own report; docs/BENCHMARKS.md quotes one such run.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
peers="$root/bench/peers"
seconds="${1:-5}"
stride="${STRIDE_BIN:-$root/target/debug/stride}"
python="$peers/.venv/bin/python"
[ -x "$stride" ] || { echo "build first: cargo build -p stride-deploy" >&2; exit 2; }
[ -x "$python" ] || { echo "set up first: bash bench/peers/setup.sh" >&2; exit 2; }

status=0
# optional_peer NAME VENV_PYTHON SCRIPT SOURCE_VAR MARKER SETUP: both thread counts, or one
# line saying how to set the peer up.
optional_peer() {
  local name="$1" py="$2" script="$3" var="$4" marker="$5" setup="$6" dir="${!4:-}" threads rc
  if [ ! -x "$py" ] || [ -z "$dir" ] || [ ! -f "$dir/$marker" ]; then
    echo "== $name not set up: bash bench/peers/$setup, and $var=<checkout> (bench/peers/README.md, \"$name\")"
    return 0
  fi
  for threads in 2 1; do
    echo "== $name, $threads thread$([ "$threads" = 1 ] || echo s)"
    set +e
    "$py" "$peers/$script" --threads "$threads" --seconds "$seconds" 2>/dev/null | grep -v '^{'
    rc="${PIPESTATUS[0]}"
    set -e
    if [ "$rc" != 0 ]; then
      echo "== $name, $threads thread(s) failed (exit $rc): rerun $script to see its errors"
      status=1
    fi
  done
}

for round in 1 2; do
  for precision in auto f32; do
    echo "== stride, precision $precision (round $round of 2)"
    "$stride" bench learner --seconds "$seconds" --precision "$precision" 2>/dev/null
  done
  if [ "$round" = 1 ]; then
    echo "== d3rlpy, 2 threads"
    "$python" "$peers/d3rlpy_cql.py" --threads 2 --seconds "$seconds" 2>/dev/null | grep -v '^{'
    echo "== d3rlpy, 1 thread"
    "$python" "$peers/d3rlpy_cql.py" --threads 1 --seconds "$seconds" 2>/dev/null | grep -v '^{'
    optional_peer CORL "$peers/.venv-corl/bin/python" corl_cql.py CORL_DIR \
      algorithms/offline/cql.py setup_corl.sh
    optional_peer JaxCQL "$peers/.venv-jaxcql/bin/python" jaxcql_cql.py JAXCQL_DIR \
      JaxCQL/conservative_sac.py setup_jaxcql.sh
  fi
done
exit "$status"
