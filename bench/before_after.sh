#!/usr/bin/env bash
# Alternates two stride binaries on the ingest, sampling and learner benchmarks
# in one window, so that a change's speed is compared on the same machine at
# the same time (docs/BENCHMARKS.md quotes its output).
#
#   git worktree add /tmp/before <commit> && (cd /tmp/before && CARGO_TARGET_DIR=/tmp/before-target cargo build -p stride-deploy)
#   cargo build -p stride-deploy
#   bash bench/before_after.sh /tmp/before-target/debug/stride target/debug/stride [rounds] [seconds]
set -euo pipefail
before="${1:?the binary before the change}"
after="${2:?the binary after the change}"
rounds="${3:-2}"
seconds="${4:-4}"
for round in $(seq 1 "$rounds"); do
  for which in before after; do
    bin="$before"
    [ "$which" = after ] && bin="$after"
    for bench in ingest sample learner; do
      echo "=== round $round $which $bench"
      "$bin" bench "$bench" --seconds "$seconds" 2>/dev/null | grep -vE '^\s*$'
    done
  done
done
