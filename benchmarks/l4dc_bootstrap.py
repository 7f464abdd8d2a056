"""The L4DC 2024 assured safe volume for k = 0 .. K outliers, with a bootstrap spread of the
k-th order statistic, from a finished ``--verification l4dc2024`` run folder.

The one-pass level with k outliers is the (k + 1)-th largest V among the violators of the
uniform sample of N states; the assured volume is the share of the domain with V above it.
A bootstrap replicate draws the N states again with replacement (each violator then appears
Binomial(N, 1/N) times, drawn independently: the multinomial's marginals, whose dependence
is negligible at N >> the violators) and takes the same order statistic; the volume at a level is read
off ``--volume-samples`` uniform states' values of the network (computed here by
``deepreach_loop``'s float32 forward pass, which agrees with reachbench's V to ~2e-7).

Several independent run folders (their spread, each one's bootstrap, the eps-volume figure):
``benchmarks/l4dc_samples.py``.

Usage::

    python benchmarks/l4dc_bootstrap.py RUN_FOLDER DEEPREACH_RUN_DIR [--k 10] [--boot 2000]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def order_statistic(values: np.ndarray, counts: np.ndarray, k: int) -> float:
    """The (k + 1)-th largest of ``values`` repeated ``counts`` times (-inf: too few: the
    level falls to the least value, i.e. every marked state is kept)."""
    order = np.argsort(values)[::-1]
    cum = np.cumsum(counts[order])
    pos = np.searchsorted(cum, k + 1)
    return float(values[order][pos]) if pos < len(order) else 0.0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder")
    parser.add_argument("deepreach_run")
    parser.add_argument("--k", type=int, default=10)
    parser.add_argument("--boot", type=int, default=2000)
    parser.add_argument("--volume", type=int, default=200_000)
    parser.add_argument("--seed", type=int, default=11)
    args = parser.parse_args(argv)
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import deepreach_loop as dl

    folder = Path(args.folder)
    (path,) = [p for p in (folder / "rollouts").glob("neural-*.npz")
               if not p.stem.endswith("-examples")]  # the one pass's own (uniform) sample
    saved = np.load(path)
    manifest = json.loads((folder / "manifest.json").read_text())
    delta = manifest["evaluation"]["rollouts"][f"neural/{path.stem.split('-', 1)[1]}"]["delta"]
    n = int(delta["samples"])
    viol = np.asarray(saved["value"])[np.asarray(saved["failed"], dtype=bool)]
    torch.set_num_threads(1)
    run = dl.load_run(args.deepreach_run)
    rng = np.random.default_rng(args.seed)
    lo = np.array([-1.0] * (run.state_dim - len(dl.headings(run))) + [-np.pi] * len(dl.headings(run)))
    vol = []
    for s in range(0, args.volume, 20_000):
        x = torch.tensor(rng.uniform(lo, -lo, (min(20_000, args.volume - s), lo.size)),
                         dtype=dl.DTYPE)
        vol.append(dl.value(run, run.tmax, x).double().numpy())
    vol = np.sort(np.concatenate(vol))

    def volume(level: float) -> float:
        return 100.0 * (vol.size - np.searchsorted(vol, level, side="right")) / vol.size

    print(f"N = {n:,}, marked {saved['value'].size:,}, violators {viol.size}, "
          f"volume states {vol.size:,}, bootstrap {args.boot}; learned {volume(0.0):.2f} %")
    curve = folder / "outlier_curves" / f"{path.stem}.npz"  # the run's own eps and volume
    run_curve = dict(np.load(curve)) if curve.is_file() else None
    print("| k | certified eps | level | assured safe volume % (run; here) | bootstrap median "
          "| 5-95 % |")
    print("|---|---|---|---|---|---|")
    ones = np.ones(viol.size, dtype=np.int64)
    draws = rng.binomial(n, 1.0 / n, size=(args.boot, viol.size))
    for k in range(args.k + 1):
        level = order_statistic(viol, ones, k)
        boot = np.array([volume(order_statistic(viol, c, k)) for c in draws])
        lo5, med, hi95 = np.percentile(boot, [5, 50, 95])
        eps, ours = ("", "")
        if run_curve is not None and k < len(run_curve["k"]):
            eps, ours = f"{run_curve['epsilon'][k]:.3g}", f"{run_curve['volume_pct'][k]:.2f}; "
        print(f"| {k} | {eps} | {level:.4f} | {ours}{volume(level):.2f} | {med:.2f} "
              f"| {lo5:.2f}-{hi95:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
