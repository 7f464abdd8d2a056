"""Certifying a solver's controller from rollouts: violation rates, their binomial bounds,
and the delta levels of the papers' protocols (scenario rounds, the one pass, conformal)."""
