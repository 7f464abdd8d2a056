"""``reachbench card RUN_DIR``: the model card a DeepReach run folder implies.

The card (:mod:`reachbench.core.card`) states what ``reachbench verify RUN_DIR`` reads
from the folder -- the system and its parameters, the network, the normalisation of the
dynamics class -- so that the same model can be verified outside the folder with
``--card`` (and edited where the class differs from the one reachbench knows).
"""

from __future__ import annotations

import sys
from pathlib import Path

from reachbench.core.errors import UsageError

EPILOG = """examples:
  reachbench card ../shared/models/deepreach-verification/dubins3dexpertavoidtube
  reachbench card RUN_DIR --out dubins.toml && reachbench verify --card dubins.toml
"""


def add_parser(sub) -> None:
    """Register ``reachbench card``."""
    import argparse

    p = sub.add_parser("card", help="print the model card a DeepReach run folder implies",
                       description="Print (or write) the model card (TOML) of a DeepReach run "
                                   "folder: what `reachbench verify RUN_DIR` reads from it, for "
                                   "`--card`. On stdout the weights are an absolute path; with "
                                   "--out, relative to the card's folder.",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a DeepReach run folder")
    p.add_argument("--out", type=Path, metavar="FILE", help="write the card here, not to stdout")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.add_argument("--checkpoint-epoch", type=int, metavar="N",
                   help="the card of model_epoch_NNNN.pth instead of model_final.pth")


def cmd_card(args) -> int:
    """Print or write the card; exit 2 (one line, nothing written) for bad input."""
    from reachbench.cli.folders import check_destination
    from reachbench.core.card import to_toml
    from reachbench.harness.runners.neural import run_folder_card

    out = args.out
    if out is not None:
        check_destination(out, "--out")
        if out.exists() and not args.overwrite:
            raise UsageError(f"--out {out}: exists; pass --overwrite to replace it")
    card = run_folder_card(args.run_dir, args.checkpoint_epoch,
                           None if out is None else out.resolve().parent)
    text = to_toml(card, header=f"reachbench model card of the DeepReach run folder "
                                f"{Path(args.run_dir).resolve()}")
    if out is None:
        sys.stdout.write(text)
        return 0
    from reachbench.core.io import atomic_open

    with atomic_open(out, "w") as fh:
        fh.write(text)
    print(f"wrote {out}")
    return 0


HANDLERS = {"card": cmd_card}
