"""A model that returns NaN or inf says so, not "max error inf (damaged weights)" (issue 26)."""

import numpy as np
import pytest

import reachbench
from reachbench.core.errors import UsageError

SIZE = {"grid": 11, "times": 3, "rollout_samples": 0, "reference_check": "off"}


@pytest.mark.parametrize("bad, words", [(np.nan, "NaN at 1,"), (np.inf, "inf at 1,")])
def test_a_callable_returning_nan_or_inf_is_named_by_what_it_returned(tmp_path, bad, words):
    def value(t, x):  # non-finite on the half x0 > 0.5 of the domain [-1, 1]
        return np.where(x[:, 0] > 0.5, bad, x[:, 0])

    out = tmp_path / "never"
    with pytest.raises(UsageError) as info:
        reachbench.verify(value, "integrator2d", out=out, results=tmp_path / "results", **SIZE)
    line = str(info.value)
    assert f"returned {words}" in line and "of 4,096 states" in line and "tau = 0" in line, line
    assert "max error inf" not in line and "\n" not in line
    assert not out.exists()
