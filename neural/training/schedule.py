"""Learning-rate schedules as pure functions of the step (nothing to save or restore)."""

from __future__ import annotations

import math

from .config import TrainingConfig


def learning_rate(config: TrainingConfig, step: int) -> float:
    """The learning rate of ``step`` (0-based) under ``config.lr_schedule``.

    ``constant`` keeps ``lr``; ``cosine`` and ``step`` decay to ``lr * lr_final_ratio``
    over the last ``lr_decay_fraction`` of all steps, smoothly or at once.
    """
    lr = config.lr
    total = config.total_steps
    start = total - round(config.lr_decay_fraction * total)
    if config.lr_schedule == "constant" or step < start or total <= start:
        return lr
    low = lr * config.lr_final_ratio
    if config.lr_schedule == "step":
        return low
    progress = (step - start) / max(1, total - 1 - start)
    return low + (lr - low) * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))
