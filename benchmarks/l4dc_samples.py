"""The L4DC 2024 assured safe volume over several independent samples, k = 0 .. K, beside a
bootstrap of each, and the eps-against-volume figure with the paper's points.

Each RUN_FOLDER is one finished ``reachbench verify ... --verification l4dc2024 --rollout-seed
S`` run: an independent uniform sample of N states. From each it reads the run's own curve
(``outlier_curves/<solver>-<disturbance>.npz``: per k the certified eps, the level and the
assured volume the run measured on its ``--volume-samples`` states) and the sample itself
(``rollouts/<solver>-<disturbance>.npz``: V and the outcome of every marked state; N from
the manifest). Per k it gives each sample's assured volume, their mean, standard deviation
and min-max (the sampling spread a single run does not show), and per sample the 5-95 % of a
bootstrap of the whole one-pass estimate: the N states are drawn again with replacement
(multinomially: how many of the N draws fall among the marked states is Binomial(N, m / N),
and those are spread uniformly over the m marked states; independent Binomial(N, 1/N) counts
per state would inflate the volume's variance by 1 / (1 - m / N), over 2x in SD at 80 %
marked), the level is the (k + 1)-th largest V among the drawn violators and the volume the
drawn share above it. The bootstrap's volumes are read off the sample's own N
states, so its band sits about the sample's volume estimate (N states), not the run's
(``--volume-samples`` states): their difference is the volume estimate's own noise. A
bootstrap of an extreme order statistic never draws a level above the sample's largest
violator, so at small k its band is one-sided: the independent samples are the spread.

Usage::

    python benchmarks/l4dc_samples.py RUN_FOLDER [RUN_FOLDER ...] [--k 10] [--boot 2000]
        [--figure reports/figures/l4dc_eps_volume.png] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Lin & Bansal (L4DC 2024), multi-vehicle, beta = 1e-16, eps = 10^-3.5 (99.968 %): the
#: assured safe volume with k = 0 at N ~ 116 K (Fig. 2b, read off the plot) and with
#: k = 36 outliers at N ~ 368 K (``../shared/reference/deepreach-models.md``).
PAPER = ({"epsilon": 10 ** -3.5, "volume_pct": 69.0, "label": "paper, k = 0 (N ~ 116 K)"},
         {"epsilon": 10 ** -3.5, "volume_pct": 80.0, "label": "paper, k = 36 (N ~ 368 K)"})
FIGURE = Path(__file__).resolve().parents[1] / "reports" / "figures" / "l4dc_eps_volume.png"
CHUNK = 50  # bootstrap replicates drawn at once: CHUNK x marked states of int64


@dataclass(frozen=True)
class Sample:
    """One run folder: its sample (marked states' V and outcome, N) and its own curve."""

    name: str
    n: int
    values: np.ndarray  # V of the marked states
    failed: np.ndarray  # bool, their outcome
    curve: dict  # k, epsilon, delta, volume_pct (the run's, on its volume states)

    def volume(self, k: int) -> float:
        return float(self.curve["volume_pct"][k])

    def epsilon(self, k: int) -> float:
        return float(self.curve["epsilon"][k])


def read_sample(folder: str | Path) -> Sample:
    """The one-pass sample and curve of a finished ``--verification l4dc2024`` run folder.

    Raises
    ------
    SystemExit
        One line, for a folder that is not such a run (no curve, several, no sample).
    """
    folder = Path(folder)
    curves = sorted((folder / "outlier_curves").glob("*.npz"))
    if len(curves) != 1:
        raise SystemExit(f"{folder}: {len(curves)} outlier curves (outlier_curves/*.npz); give "
                         "a finished `--verification l4dc2024` run of one solver")
    stem = curves[0].stem
    rollouts = folder / "rollouts" / f"{stem}.npz"
    manifest = json.loads((folder / "manifest.json").read_text())
    solver, disturbance = stem.split("-", 1)
    delta = manifest["evaluation"]["rollouts"][f"{solver}/{disturbance}"]["delta"]
    with np.load(curves[0]) as c, np.load(rollouts) as r:
        curve = {key: np.asarray(c[key]) for key in ("k", "epsilon", "delta", "volume_pct")}
        if str(c["sense"]) != "avoid":
            raise SystemExit(f"{folder}: a {c['sense']} curve; this aggregate reads safe volumes")
        values, failed = np.asarray(r["value"], float), np.asarray(r["failed"], bool)
    return Sample(folder.name, int(delta["samples"]), values, failed, curve)


def levels(viol_desc: np.ndarray, counts: np.ndarray, k: int) -> np.ndarray:
    """Per replicate (rows of ``counts``), the (k + 1)-th largest of the violators' V (sorted
    descending) repeated ``counts`` times; 0 where fewer are drawn (every marked state kept,
    as the run does)."""
    if viol_desc.size == 0:
        return np.zeros(counts.shape[0])
    pos = (np.cumsum(counts, axis=1) < k + 1).sum(axis=1)
    return np.where(pos < viol_desc.size, viol_desc[np.minimum(pos, viol_desc.size - 1)], 0.0)


def volumes(values: np.ndarray, viol: np.ndarray, n: int, counts: np.ndarray, ks) -> np.ndarray:
    """``(len(ks), rows)`` assured volumes (%) of the draws ``counts`` (rows, marked states).

    ``values``: the marked states' V ascending; ``viol``: the violators' indices into it, V
    descending; each row counts how often each marked state was drawn among the N. With
    ``counts`` all ones it is the sample's own estimate (the curve's ``sample_volume_pct``).
    """
    rows = counts.shape[0]
    above = np.cumsum(counts[:, ::-1], axis=1)[:, ::-1]  # drawn states at or above each
    above = np.concatenate([above, np.zeros((rows, 1), above.dtype)], axis=1)
    out = np.empty((len(ks), rows))
    for i, k in enumerate(ks):
        level = levels(values[viol], counts[:, viol], k)
        first = np.searchsorted(values, level, side="right")  # the claim is V > level
        out[i] = 100.0 * above[np.arange(rows), first] / n
    return out


def bootstrap(sample: Sample, ks, boot: int, rng) -> np.ndarray:
    """``(len(ks), boot)`` assured volumes (%) of bootstrap replicates of ``sample``."""
    order = np.argsort(sample.values)
    values, failed = sample.values[order], sample.failed[order]
    viol = np.flatnonzero(failed)[::-1]  # the violators, V descending
    out = np.empty((len(ks), boot))
    for start in range(0, boot, CHUNK):
        rows = min(CHUNK, boot - start)
        drawn = rng.binomial(sample.n, values.size / sample.n, size=rows)  # among the marked
        counts = rng.multinomial(drawn, np.full(values.size, 1.0 / values.size))
        out[:, start:start + rows] = volumes(values, viol, sample.n, counts, ks)
    return out


def own_estimate(sample: Sample, ks) -> np.ndarray:
    """Per k the sample's own volume estimate (%): its N states, each drawn once (the centre
    of its bootstrap band; the run's curve calls it ``sample_volume_pct``)."""
    order = np.argsort(sample.values)
    viol = np.flatnonzero(sample.failed[order])[::-1]
    ones = np.ones((1, order.size), dtype=np.int64)
    return volumes(sample.values[order], viol, sample.n, ones, ks)[:, 0]


def aggregate(samples: list[Sample], ks, boot: int = 2000, seed: int = 11) -> list[dict]:
    """Per k: eps, each sample's assured volume, mean, SD, min, max, and each sample's
    bootstrap 5 / 50 / 95 % (``boot = 0``: no bootstrap)."""
    rng = np.random.default_rng(seed)
    boots = [bootstrap(s, ks, boot, rng) if boot else None for s in samples]
    own = [own_estimate(s, ks) for s in samples]
    rows = []
    for i, k in enumerate(ks):
        vol = np.array([s.volume(k) for s in samples])
        eps = sorted({round(s.epsilon(k), 12) for s in samples})
        rows.append({"k": int(k), "epsilon": eps, "volumes": vol.tolist(),
                     "mean": float(vol.mean()),
                     "sd": float(vol.std(ddof=1)) if vol.size > 1 else float("nan"),
                     "min": float(vol.min()), "max": float(vol.max()),
                     "sample_volumes": [float(o[i]) for o in own],
                     "bootstrap": [None if b is None else
                                   [float(v) for v in np.percentile(b[i], [5, 50, 95])]
                                   for b in boots]})
    return rows


def table(samples: list[Sample], rows: list[dict]) -> str:
    """The markdown table: k, eps, each sample's volume (bootstrap 5-95 %), mean, SD, range."""
    head = (["k", "certified eps"] + [f"{s.name} % (5-95 %)" for s in samples]
            + ["mean %", "SD", "min-max"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r["k"]), "/".join(f"{e:.3g}" for e in r["epsilon"])]
        for v, b in zip(r["volumes"], r["bootstrap"]):
            cells.append(f"{v:.2f}" + ("" if b is None else f" ({b[0]:.2f}-{b[2]:.2f})"))
        cells += [f"{r['mean']:.2f}", f"{r['sd']:.2f}", f"{r['min']:.2f}-{r['max']:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(samples: list[Sample], ks, path: Path, rows: list[dict] | None = None) -> Path:
    """Assured safe volume (y) against certified eps (x, log), one curve per sample (its
    bootstrap 5-95 % shaded when ``rows`` hold one), the paper's two points marked."""
    from reachbench.reporting.plotting import _pyplot, save_figure

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for j, s in enumerate(samples):
        eps = [s.epsilon(k) for k in ks]
        line, = ax.plot(eps, [s.volume(k) for k in ks], "-o", ms=3, lw=1,
                        label=f"{s.name} (N = {s.n:,})")
        band = [r["bootstrap"][j] for r in rows or ()]
        if band and all(b is not None for b in band):
            ax.fill_between(eps, [b[0] for b in band], [b[2] for b in band],
                            color=line.get_color(), alpha=0.12, lw=0)
    for point, marker in zip(PAPER, ("*", "D")):
        ax.plot(point["epsilon"], point["volume_pct"], marker, ms=10, color="black",
                label=point["label"])
    ax.set_title("L4DC 2024 one pass, one curve per independent sample (shaded: its "
                 "bootstrap 5-95 %)", fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel(f"certified eps (k = {ks[0]} .. {ks[-1]} outliers, left to right)")
    ax.set_ylabel("assured safe volume (% of the domain)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", metavar="RUN_FOLDER")
    parser.add_argument("--k", type=int, default=10, help="largest k (default 10)")
    parser.add_argument("--boot", type=int, default=2000, help="replicates per sample (0: none)")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--figure", type=Path, default=FIGURE)
    parser.add_argument("--json", type=Path, help="write the rows here too")
    args = parser.parse_args(argv)
    samples = [read_sample(f) for f in args.folders]
    short = [s.name for s in samples if len(s.curve["k"]) <= args.k]
    if short:
        raise SystemExit(f"--k {args.k}: the curves of {', '.join(short)} stop earlier")
    ks = list(range(args.k + 1))
    rows = aggregate(samples, ks, args.boot, args.seed)
    for j, s in enumerate(samples):
        print(f"{s.name}: N = {s.n:,}, marked {s.values.size:,}, violators "
              f"{int(s.failed.sum())}; at k = 0 the run's volume {s.volume(0):.2f} % (its "
              f"volume states), the sample's own {rows[0]['sample_volumes'][j]:.2f} % (its N "
              "states: the bootstrap's centre)")
    print(table(samples, rows))
    print(f"figure: {figure(samples, ks, args.figure, rows)}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
