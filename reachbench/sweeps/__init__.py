"""Sweeps: every combination of a parameter grid as one ``reachbench run``, on dask.distributed.

* :mod:`~reachbench.sweeps.spec` -- the TOML specification and its cells;
* :mod:`~reachbench.sweeps.cells` -- cells as checked run specifications, finished-cell
  detection (resume), and the functions a worker runs;
* :mod:`~reachbench.sweeps.engine` -- the dask engine (a LocalCluster of one-thread
  worker processes, or ``--scheduler ADDRESS``);
* :mod:`~reachbench.sweeps.aggregate`, :mod:`~reachbench.sweeps.figures`,
  :mod:`~reachbench.sweeps.report` -- ``sweep.csv``, the summary, figures and report;
* :mod:`~reachbench.sweeps.command` -- ``reachbench sweep``.

From Python::

    from reachbench.cli.run import run_command
    from reachbench.sweeps import cells, engine, spec
    from reachbench.sweeps.report import write_outputs

    sweep = spec.load("activation-sweep.toml")
    planned = cells.plan(sweep, out, results, run_command())
    write_outputs(out, sweep, engine.run(planned, out, workers=2))

Nothing here imports dask, torch or numba at module level.
"""
