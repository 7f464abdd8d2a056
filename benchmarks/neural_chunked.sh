#!/usr/bin/env bash
# Tuning helper: run bench_neural_air3d.py in chunks of at most CHUNK minutes, taking the
# shared CPU lock for each chunk only, so long proxy runs leave room for others.
#   CHUNK=9 benchmarks/neural_chunked.sh --workdir /tmp/run --neural-set steps=30000 ...
set -u
chunk=${CHUNK:-9}
lock=${LOCK:-/tmp/reachbench-cpu.lock}
first=1
while :; do
  if [ $first = 1 ]; then extra=(); else extra=(--resume); fi
  flock "$lock" python benchmarks/bench_neural_air3d.py --chunk-minutes "$chunk" "${extra[@]}" "$@"
  rc=$?
  first=0
  [ $rc = 75 ] || exit $rc
  sleep 5  # let a waiting job take the lock
done
