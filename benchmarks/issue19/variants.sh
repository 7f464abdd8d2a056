#!/usr/bin/env bash
# The 2026-12-22 training variants of car5d and narrowpassage10d (reports/BENCHMARKS.md,
# "car5d and narrowpassage10d on 2 idle cores"), one run at a time on an idle machine:
#   THREADS=2 benchmarks/issue19/variants.sh car5d NAME [--neural-set KEY=VALUE ...]
#   THREADS=2 benchmarks/issue19/variants.sh narrowpassage10d NAME [--neural-set ...]
# Each run writes OUT/NAME (a run folder) and OUT/NAME.log with its wall time and load.
set -euo pipefail
cd "$(dirname "$0")/../.."
system=$1; name=$2; shift 2
out=${OUT:-results/runs/issue19}
mkdir -p "$out"
case $system in
  car5d) args=(--solvers grid,neural --grid 31,15,21,15,11 --accuracy very_high
               --rollout-samples 2000 --rollout-rounds 0) ;;
  narrowpassage10d) args=(--solvers neural --reference single-car --eval-samples 200000
                          --rollout-samples 5000 --rollout-rounds 1) ;;
  *) echo "variants.sh: system $system: choose car5d or narrowpassage10d" >&2; exit 2 ;;
esac
start=$(date -u +%H:%M:%S)
/usr/bin/time -f "wall %e s cpu %U+%S" reachbench run "$system" "${args[@]}" --profile quick \
  --dtype float32 --rollout-dt 0.01 --threads "${THREADS:-2}" --out "$out/$name" --overwrite "$@" \
  > "$out/$name.log" 2>&1
echo "start $start end $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg)" >> "$out/$name.log"
