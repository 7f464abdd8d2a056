"""Commands about systems and solvers: ``list``, ``check-system`` and ``warmup``."""

from __future__ import annotations


def add_list(sub) -> None:
    p = sub.add_parser("list", help="list systems or solvers",
                       description="List the registered systems (with parameters) or solvers.")
    p.add_argument("what", choices=("systems", "solvers"))


def add_warmup(sub) -> None:
    sub.add_parser("warmup", help="compile the numba kernels once (they are cached on disk)",
                   description="Compile (or load from numba's on-disk cache) the grid kernels.")


def add_check_system(sub) -> None:
    p = sub.add_parser(
        "check-system", help="run the contract checks of every built-in system on a system",
        description="Check a system (a built-in name, FILE.py:CLASS, MODULE:CLASS or an "
                    "entry point) against the contract every built-in system passes: "
                    "numpy/torch parity, the Hamiltonian against brute force over the input "
                    "boxes, the optimal inputs, the dissipation bounds, the shapes of target "
                    "and obstacle, the domain and periodic axes. With --dynamics PATH, SPEC "
                    "is a DeepReach run folder: the class its orig_opt.pickle names is built "
                    "from your checkout (as `reachbench verify RUN_DIR --dynamics PATH` "
                    "does) and checked as adapted, and against itself: its hamiltonian "
                    "against dvds . dsdt at its optimal inputs, the optimal inputs against "
                    "inputs drawn from their boxes, io_to_value(coord_to_input(x)) at t = 0 "
                    "against boundary_fn, the Lax-Friedrichs bounds against |dsdt| at random "
                    "inputs (at random costates and the network's gradients). Exit status: "
                    "0 all pass, 1 a check failed (one line each), 2 bad input.")
    p.add_argument("system", metavar="SPEC", help="e.g. my_system.py:MySystem, or RUN_DIR "
                   "with --dynamics")
    p.add_argument("--dynamics", metavar="PATH", help="your DeepReach checkout (or its "
                   "dynamics/dynamics.py): SPEC is then a DeepReach run folder")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="check with a parameter overridden (repeatable)")


def cmd_list(args) -> int:
    from reachbench.harness.solvers import SOLVERS
    from reachbench.core.systems import SYSTEMS

    if args.what == "solvers":
        for s in SOLVERS.values():
            reason = s.unavailable()  # finds optional packages without importing them
            print(f"{s.name:8s} {s.description}" + (f" [unavailable: {reason}]" if reason else ""))
        return 0
    for name, cls in SYSTEMS.items():
        print(describe_system(name, cls))
    from reachbench.core.systems.external import entry_points

    # installed packages' systems: listed from their metadata, never imported here
    for name, ep in sorted(entry_points().items()):
        dist = getattr(ep.dist, "name", None) or "an installed package"
        shadow = " (shadowed by the built-in of that name)" if name in SYSTEMS else ""
        print(f"{name}: from {dist}, entry point {ep.value}{shadow}\n"
              f"  (its axes and parameters: reachbench check-system {name})")
    return 0


def describe_system(name: str, cls) -> str:
    """The ``list systems`` entry of a system class: description, axes, parameters."""
    from reachbench.core.systems import parameter_table

    lines = [f"{name}: {cls.description}",
             f"  axes: {', '.join(cls.axis_names)}"
             + (f" (periodic: {', '.join(cls.axis_names[i] for i in cls.periodic_axes)})"
                if cls.periodic_axes else "")]
    for pname, default, help_ in parameter_table(cls):
        lines.append(f"    {pname:10s} = {default!r:8}  {help_}")
    return "\n".join(lines)


def cmd_check_system(args) -> int:
    from reachbench.core.systems import make_system
    from reachbench.core.systems.contract import CHECKS, run_checks
    from reachbench.harness.request import parse_overrides

    names = list(CHECKS)
    if getattr(args, "dynamics", None) is not None:
        from reachbench.harness.runners.neural import class_check

        description, failures, extra = class_check(args.system, args.dynamics,
                                                   parse_overrides(args.set, "--set"))
        print(description)
        names += extra
    else:
        system = make_system(args.system, parse_overrides(args.set, "--set"))
        print(describe_system(args.system, type(system)))
        failures = run_checks(system)
    for check, line in failures:
        print(f"FAIL {check}: {line}")
    failed = {c for c, _ in failures}
    print(f"{len(names) - len(failed)} of {len(names)} checks passed"
          + (f"; failed: {', '.join(sorted(failed))} (fix the system before trusting a run "
             "of it)" if failed else ""))
    return 1 if failures else 0


def cmd_warmup(args) -> int:
    from reachbench.harness.solvers import SOLVERS

    for info in SOLVERS.values():
        runner = info.load()
        if hasattr(runner, "warmup"):  # solvers with ahead-of-time compiled code
            print(runner.warmup())
    return 0


HANDLERS: dict = {"list": cmd_list, "check-system": cmd_check_system, "warmup": cmd_warmup}
