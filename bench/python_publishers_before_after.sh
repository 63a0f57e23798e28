#!/usr/bin/env bash
# Python actor publishing cost, the Python publishers (before) against the Rust
# client through stride_actor._native (after), alternated against one replay.
set -euo pipefail
# Usage: OLD=<worktree of the older commit> bench/python_publishers_before_after.sh
# (run from the checkout; the venv is the checkout's: bash actor/python/setup_venv.sh).
NEW="$(pwd)"
: "${OLD:?set OLD to a worktree of the commit to compare against}"
PY="$NEW/actor/python"/.venv/bin/python
P=stride/bench-py-$$
D=/tmp/bench-py-rec-$$
"${STRIDE:-target/debug/stride}" replay --service-prefix $P --record-dir $D --listen 127.0.0.1:47311 > /tmp/bench-py-replay.log 2>&1 &
R=$!
sleep 2
head -c 300 /proc/stat | head -1
for round in 1 2; do
  for which in old new; do
    if [ $which = old ]; then dir="$OLD/actor/python"; else dir="$NEW/actor/python"; fi
    echo -n "$which round $round: "
    (cd $dir && $PY -m stride_actor.bench --service-prefix $P --replay http://127.0.0.1:47311 --rounds 1 --episodes 8)
  done
done
head -1 /proc/stat
kill $R; wait $R || true
rm -rf $D
