"""The ``reachbench`` command line: the parser of every command, and :func:`main`.

Exit codes: 0 success, 1 a check failed, 2 bad input (one line on stderr), 3 a
computation diverged. Heavy packages (numba, torch) are imported only by the
commands that need them, so ``reachbench --help`` answers at once. The commands live
in :mod:`~reachbench.cli.run` (run, verify), :mod:`~reachbench.cli.systems` (list,
check-system, warmup), :mod:`~reachbench.cli.folders` (report, compare, check) and
:mod:`~reachbench.cli.card` (card).
"""

from __future__ import annotations

import argparse
import logging
import sys

from reachbench.core.errors import ReachbenchError


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump) and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``reachbench`` and all its commands (imports nothing heavy)."""
    from reachbench.cli import card, folders, run, systems
    from reachbench.sweeps.command import add_parser as add_sweep

    parser = _Parser(
        prog="reachbench",
        description="Verify and benchmark Hamilton-Jacobi reachability solvers.",
        epilog="Run `reachbench COMMAND --help` for each command's options.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument("-q", "--quiet", action="store_true", help="only errors")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run.add_run(sub)
    run.add_run(sub, verify=True)
    systems.add_list(sub)
    systems.add_warmup(sub)
    systems.add_check_system(sub)
    add_sweep(sub)
    folders.add_parsers(sub)
    card.add_parser(sub)
    return parser


def _configure_logging(verbose: int, quiet: bool) -> None:
    level = logging.ERROR if quiet else (
        logging.DEBUG if verbose > 1 else logging.INFO if verbose or sys.stderr.isatty()
        else logging.WARNING)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    for name in ("reachbench", "gridsolver", "neural"):
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(level)
        logger.propagate = False
    # progress lines of long work show off a terminal too (CI logs, nohup), unless --quiet
    logging.getLogger("reachbench.progress").setLevel(logging.ERROR if quiet else logging.INFO)


def cmd_sweep(args) -> int:
    from reachbench.cli.run import run_command
    from reachbench.sweeps.command import cmd_sweep as sweep

    return sweep(args, run_command())


def disk_error(exc: OSError) -> str | None:
    """The one line for an OSError of a disk that refuses writes (``None``: another error).

    Whatever the run had staged is already gone when this is printed
    (:func:`reachbench.harness.run.execute` discards it); the line says so.
    """
    import errno

    if exc.errno == errno.ENAMETOOLONG:  # a path given on the command line, before any work
        name = str(exc.filename or "")
        shown = name if len(name) <= 60 else f"{name[:40]}...{name[-12:]} ({len(name)} chars)"
        return f"{shown}: file name too long; choose a shorter path"
    if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM):
        return None
    where = f" {exc.filename}" if exc.filename else ""
    return (f"cannot write{where} ({exc.strerror}); nothing was published: free space, or "
            "choose another --out or --results")


def main(argv: list[str] | None = None) -> int:
    """Run ``reachbench ARGV``; the exit code (see the module's docstring)."""
    from reachbench.core.threads import apply_wait_policy

    apply_wait_policy()  # before torch or numba loads libgomp, which reads it only then
    parser = build_parser()
    args = parser.parse_args(argv)
    _configure_logging(args.verbose, args.quiet)
    from reachbench.cli import card, folders, run, systems

    handlers = {"run": run.cmd_run, "verify": run.cmd_run, "sweep": cmd_sweep,
                **systems.HANDLERS, **folders.HANDLERS, **card.HANDLERS}
    try:
        return handlers[args.command](args)
    except ReachbenchError as exc:
        print(f"reachbench: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:  # a disk that fills or turns read-only mid-run: one line, exit 2
        line = disk_error(exc)
        if line is None:
            raise
        print(f"reachbench: error: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("reachbench: interrupted", file=sys.stderr)
        return 130

