"""Turn a training checkpoint (``checkpoint.pt``) into a model ``--checkpoint`` loads.

For evaluating a training run part-way, e.g. when a benchmark's time runs out before the
schedule ends: the weights at the checkpoint's step, with a ``config.json`` that records
that step and the planned total, so that the report says what was evaluated.

Usage::

    python benchmarks/checkpoint_to_model.py results/cache/neural/KEY OUT_FOLDER
    reachbench run SYSTEM --solvers neural --checkpoint OUT_FOLDER/model.pt ...
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    import neural
    from neural.io.checkpoint import CHECKPOINT, load_checkpoint, save_model
    from neural.training.config import TrainingConfig
    from neural.training.trainer import model_config
    from reachbench.core.systems import make_system

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("workdir", type=Path, help="a training folder holding checkpoint.pt")
    p.add_argument("out", type=Path, help="where model.pt and config.json go")
    args = p.parse_args()
    state = load_checkpoint(args.workdir / CHECKPOINT)
    ident = state["config"]
    config = TrainingConfig.from_dict(ident["training"])
    system = make_system(ident["system"], ident["parameters"])
    model = neural.build_model(system, ident["problem"], config, ident["seed"])
    model.load_state_dict(state["model"])
    args.out.mkdir(parents=True, exist_ok=True)
    save_model(args.out, model, model_config(
        model, config, ident["seed"], steps_done=int(state["step"]),
        planned_steps=config.total_steps, training_time_s=float(state["elapsed"]),
        final_loss=float(state["loss"]), from_checkpoint=str(args.workdir / CHECKPOINT)))
    print(f"{args.out / 'model.pt'}: step {state['step']} of {config.total_steps}, "
          f"{state['elapsed'] / 60:.1f} min of training, loss {state['loss']:.3e}")


if __name__ == "__main__":
    main()
