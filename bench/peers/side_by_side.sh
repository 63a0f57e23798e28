#!/usr/bin/env bash
# stride's learner and d3rlpy's CQL on the same shapes, alternately, in one
# window on this machine: stride (bf16 where the CPU has it, then f32), d3rlpy
# (2 threads, then 1), stride again in both precisions.
#
#   bash bench/peers/setup.sh                     # once: the pinned venv
#   cargo build -p stride-deploy                  # once: the binary (the dev profile, as the README)
#   bash bench/peers/side_by_side.sh [seconds]    # default 5 s per figure
#
# STRIDE_BIN picks another stride binary (e.g. target/release/stride).
# Prints each tool's own report; docs/BENCHMARKS.md quotes one such run.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
seconds="${1:-5}"
stride="${STRIDE_BIN:-$root/target/debug/stride}"
python="$root/bench/peers/.venv/bin/python"
[ -x "$stride" ] || { echo "build first: cargo build -p stride-deploy" >&2; exit 2; }
[ -x "$python" ] || { echo "set up first: bash bench/peers/setup.sh" >&2; exit 2; }

for round in 1 2; do
  for precision in auto f32; do
    echo "== stride, precision $precision (round $round of 2)"
    "$stride" bench learner --seconds "$seconds" --precision "$precision" 2>/dev/null
  done
  if [ "$round" = 1 ]; then
    echo "== d3rlpy, 2 threads"
    "$python" "$root/bench/peers/d3rlpy_cql.py" --threads 2 --seconds "$seconds" 2>/dev/null | grep -v '^{'
    echo "== d3rlpy, 1 thread"
    "$python" "$root/bench/peers/d3rlpy_cql.py" --threads 1 --seconds "$seconds" 2>/dev/null | grep -v '^{'
  fi
done
