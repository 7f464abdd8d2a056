#!/usr/bin/env bash
# Regenerate the committed 10-D example (DeepReach Fig. 4): the `quick` profile for
# narrowpassage10d (3 x 128, 6k points, 2k warm-start steps from the single-car bound,
# then 7k PDE steps; about 5 minutes on 2 idle threads with `--threads 2`) verified
# against the single-car outer bound (car5d on 31x15x21x15x11 nodes, float32, with two
# coarser solves for the error bar), rollouts from the states it marks feasible, and the
# safety-filter study (at least 1,000 feasible scenarios).
# The committed files: 2026-12-22, `make_example.sh --threads 2` on 2 idle cores; the
# network learns little beyond its boundary condition (set_beyond_boundary_pct 0.023 %),
# see reports/BENCHMARKS.md.
# Only the numbers, the reports and the PNGs are copied here.
set -euo pipefail
cd "$(dirname "$0")/../../.."
RUN=${RUN:-results/runs/narrowpassage10d-example}
DEST=reports/examples/narrowpassage10d

reachbench run narrowpassage10d --solvers neural --profile quick --reference single-car \
    --dtype float32 --eval-samples 200000 --rollout-samples 5000 --rollout-rounds 1 \
    --rollout-dt 0.01 --threads 1 \
    --out "$RUN" --overwrite "$@"

rm -rf "$DEST/figures"
mkdir -p "$DEST/figures"
cp "$RUN/metrics.csv" "$RUN/manifest.json" "$RUN/report.md" "$RUN/report.html" "$DEST/"
cp "$RUN"/figures/*.png "$DEST/figures/"
cp "$RUN/neural/training_log.csv" "$DEST/"
du -sh "$DEST"
