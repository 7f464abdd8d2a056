"""Closed-loop rollouts of a solver's safety controller: the simulation, the gradient fields
it queries, the initial states, and what each problem type counts as an outcome."""
