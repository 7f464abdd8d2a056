"""Every registered system honours the same contract, in numpy and in torch.

The checks live in :mod:`reachbench.core.systems.contract` (one copy: ``reachbench
check-system`` runs the same functions on a user's system).
"""

import pytest

from reachbench.core.systems import SYSTEMS, make_system
from reachbench.core.systems.contract import CHECKS, run_checks

NAMES = sorted(SYSTEMS)


@pytest.fixture(params=NAMES)
def system(request):
    return make_system(request.param)


@pytest.mark.parametrize("check", list(CHECKS))
def test_system_passes_the_contract(system, check):
    assert CHECKS[check](system) == []


def test_every_check_runs_and_none_is_skipped(system):
    """``run_checks`` (what check-system prints) agrees with the checks one by one."""
    assert run_checks(system) == []
    assert set(CHECKS) == {"structure", "shapes", "parity", "hamiltonian", "dissipation",
                           "periodic"}


def test_domain_and_axes_are_consistent(system):
    assert len(system.axis_names) == system.state_dim == system.domain.dim
    for a in system.periodic_axes:
        assert 0 <= a < system.state_dim
    assert system.horizon > 0
    assert system.mode in ("avoid", "reach")
    assert "horizon" in system.parameters()
