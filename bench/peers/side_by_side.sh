#!/usr/bin/env bash
# stride's learner and d3rlpy's CQL on the same shapes, alternately, in one
# window on this machine: stride, d3rlpy (2 threads, then 1), stride again.
#
#   bash bench/peers/setup.sh                     # once: the pinned venv
#   cargo build --release -p stride-deploy        # once: the binary
#   bash bench/peers/side_by_side.sh [seconds]    # default 5 s per figure
#
# Prints each tool's own report; docs/BENCHMARKS.md quotes one such run.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
seconds="${1:-5}"
stride="$root/target/release/stride"
python="$root/bench/peers/.venv/bin/python"
[ -x "$stride" ] || { echo "build first: cargo build --release -p stride-deploy" >&2; exit 2; }
[ -x "$python" ] || { echo "set up first: bash bench/peers/setup.sh" >&2; exit 2; }

echo "== stride (1 of 2)"
"$stride" bench learner --seconds "$seconds" 2>/dev/null
echo "== d3rlpy, 2 threads"
"$python" "$root/bench/peers/d3rlpy_cql.py" --threads 2 --seconds "$seconds" 2>/dev/null | grep -v '^{'
echo "== d3rlpy, 1 thread"
"$python" "$root/bench/peers/d3rlpy_cql.py" --threads 1 --seconds "$seconds" 2>/dev/null | grep -v '^{'
echo "== stride (2 of 2)"
"$stride" bench learner --seconds "$seconds" 2>/dev/null
