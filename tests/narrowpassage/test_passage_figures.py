"""Fig. 4 is drawn from any value model, and its panels show what they claim."""

import numpy as np

from reachbench.core.systems import make_system
from reachbench.reporting import passage_figures


def test_figure4_is_written_with_its_outcomes(tmp_path, linear_field):
    system = make_system("narrowpassage10d")
    field = linear_field(np.eye(10)[6] * -1.0, 1.35)  # near the boundary while car 2 is below y = 1.45
    manifest = {}
    figs = passage_figures.run_figures(tmp_path, system, {"neural": field}, "single-car", manifest)
    assert figs and (tmp_path / figs[0]["path"]).stat().st_size > 10_000
    shown = manifest["evaluation"]["fig4"]
    assert shown["nominal"]["collided"] and shown["nominal"]["interventions"] == 0
    assert shown["filtered"]["interventions"] > 0
    assert passage_figures.run_figures(tmp_path, make_system("car5d"), {"grid": field}, None, {}) == []
