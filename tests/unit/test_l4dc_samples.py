"""benchmarks/l4dc_samples.py: the L4DC assured volume over independent samples, on run
folders fabricated here (the layout a ``--verification l4dc2024`` run writes: the manifest's
sample size, ``rollouts/neural-own.npz`` and ``outlier_curves/neural-own.npz``)."""

import importlib
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
K = 10


@pytest.fixture
def m(monkeypatch):
    """The script as a module (benchmarks/ on sys.path for this test only)."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    return importlib.import_module("l4dc_samples")


def _folder(root: Path, name: str, n: int, values, failed, volume_pct) -> Path:
    folder = root / name
    (folder / "rollouts").mkdir(parents=True)
    (folder / "outlier_curves").mkdir()
    (folder / "manifest.json").write_text(json.dumps(
        {"evaluation": {"rollouts": {"neural/own": {"delta": {"samples": n}}}}}))
    np.savez(folder / "rollouts" / "neural-own.npz", value=np.asarray(values, float),
             failed=np.asarray(failed, bool))
    k = np.arange(K + 3)
    np.savez(folder / "outlier_curves" / "neural-own.npz", k=k, epsilon=1e-3 * (1 + 0.1 * k),
             delta=np.zeros(k.size), volume_pct=np.asarray(volume_pct, float),
             sense=np.array("avoid"))
    return folder


def _random_sample(rng, n=4000, marked=3200, violators=30):
    values = rng.uniform(0.0, 1.0, marked)
    failed = np.zeros(marked, bool)
    failed[rng.choice(marked, violators, replace=False)] = True
    return n, values, failed


def _by_hand(n, values, failed, k):
    """The one-pass volume of the sample itself: V above the (k + 1)-th largest violator."""
    viol = np.sort(values[failed])[::-1]
    level = viol[k] if k < viol.size else 0.0
    return 100.0 * np.sum(values > level) / n


def test_per_k_each_sample_mean_spread_and_bootstrap(m, tmp_path):
    rng = np.random.default_rng(0)
    curves = [70.0 + 2 * i + 0.5 * np.arange(K + 3) for i in range(3)]  # 70, 72, 74 at k = 0
    samples = []
    for i, curve in enumerate(curves):
        n, values, failed = _random_sample(rng)
        samples.append(m.read_sample(_folder(tmp_path, f"s{i + 1}", n, values, failed, curve)))
    ks = list(range(K + 1))
    rows = m.aggregate(samples, ks, boot=300, seed=1)
    assert [r["k"] for r in rows] == ks
    for r in rows:
        vol = np.array([c[r["k"]] for c in curves])
        assert r["volumes"] == pytest.approx(vol.tolist())
        assert (r["mean"], r["sd"], r["min"], r["max"]) == pytest.approx(
            (vol.mean(), vol.std(ddof=1), vol.min(), vol.max()))
        assert r["epsilon"] == [pytest.approx(1e-3 * (1 + 0.1 * r["k"]))]
        for s, own, band in zip(samples, r["sample_volumes"], r["bootstrap"]):
            assert own == pytest.approx(_by_hand(s.n, s.values, s.failed, r["k"]))
            assert band[0] <= band[1] <= band[2] and band[0] < own < band[2]
    assert rows[0]["sd"] == pytest.approx(2.0)


def test_the_bootstrap_spread_of_the_volume_is_the_multinomial_s(m, tmp_path):
    """No violators: the level stays 0 and the replicates' volume is the share of N draws
    that land among the marked states, Binomial(N, m / N): SD 100 sqrt(p (1 - p) / N)."""
    n, marked = 4000, 3200
    folder = _folder(tmp_path, "clean", n, np.linspace(0.01, 1, marked), np.zeros(marked, bool),
                     np.full(K + 3, 80.0))
    boot = m.bootstrap(m.read_sample(folder), [0, 5], 600, np.random.default_rng(2))
    expected = 100 * np.sqrt(0.8 * 0.2 / n)
    assert boot.std(axis=1) == pytest.approx([expected, expected], rel=0.15)
    assert boot.mean(axis=1) == pytest.approx([80.0, 80.0], abs=0.1)


def test_the_command_writes_the_table_the_json_and_the_figure(m, tmp_path, capsys):
    rng = np.random.default_rng(3)
    folders = [str(_folder(tmp_path, f"s{i}", *_random_sample(rng), 60 + np.arange(K + 3)))
               for i in (1, 2)]
    figure, rows = tmp_path / "fig" / "eps_volume.png", tmp_path / "rows.json"
    assert m.main([*folders, "--boot", "50", "--figure", str(figure), "--json", str(rows)]) == 0
    out = capsys.readouterr().out
    assert "| k | certified eps | s1 % (5-95 %) | s2 % (5-95 %) | mean % | SD | min-max |" in out
    assert "| 10 | 0.002 | 70.00 (" in out
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [r["mean"] for r in json.loads(rows.read_text())] == [60.0 + k for k in range(K + 1)]
    with pytest.raises(SystemExit, match="stop earlier"):
        m.main([*folders, "--k", str(K + 5), "--boot", "0", "--figure", str(figure)])
    with pytest.raises(SystemExit, match="0 outlier curves"):
        m.read_sample(tmp_path / "fig")
