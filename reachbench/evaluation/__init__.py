"""Scoring value functions: metrics, rollouts of safety controllers, their statistics.

:mod:`~reachbench.evaluation.stage` is the stage a run executes and
:mod:`~reachbench.evaluation.settings` its options; the rest lives in rooms by concept:
``scoring`` (errors against the reference), ``resolution`` (the reference's own error),
``rollouts`` (closed-loop simulation), ``certify`` (violation rates and delta levels),
``distributed`` (rollouts on dask workers) and ``studies`` (the 9-D three-way region,
the narrow passage's safety filter).

Imports :mod:`reachbench.core` and :mod:`reachbench.harness`; never a solver package
and never reporting.
"""
