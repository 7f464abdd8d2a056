#!/usr/bin/env bash
# Regenerate the committed 9-D example (DeepReach Fig. 3): the `quick` profile as it is
# (3 x 128, 5k points, 12k steps; about 55 min on one busy CPU thread) trained on
# collision9d, verified against the pairwise inner bound (the three pair games on 101^3
# nodes each, each solved twice: the error bar), the three-way region, and rollouts
# against both the network's own pursuer and the pairwise one. (The committed files came
# from the same settings in two steps: training, then --checkpoint; rollouts before
# recentring, see reports/BENCHMARKS.md.)
# Only the numbers, the reports and the PNGs are copied here.
set -euo pipefail
cd "$(dirname "$0")/../../.."
RUN=${RUN:-results/runs/collision9d-example}
DEST=reports/examples/collision9d

reachbench run collision9d --solvers neural --profile quick --reference pairwise \
    --reference-grid 101 --eval-samples 200000 --rollout-samples 5000 --rollout-rounds 0 \
    --rollout-disturbance both --threads 1 --out "$RUN" --overwrite "$@"

rm -rf "$DEST/figures"
mkdir -p "$DEST/figures"
cp "$RUN/metrics.csv" "$RUN/manifest.json" "$RUN/report.md" "$RUN/report.html" "$DEST/"
cp "$RUN"/figures/*.png "$DEST/figures/"
cp "$RUN/neural/training_log.csv" "$DEST/"
du -sh "$DEST"
