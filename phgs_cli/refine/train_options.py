"""How ``phgs train`` trains the refiner: :class:`TrainOptions`, torch-free so that the
command line reads its defaults without loading torch."""

from __future__ import annotations

from dataclasses import dataclass, field

from phgs_cli.errors import UsageError
from phgs_cli.refine.config import RefinerConfig

KEEP_RATIOS = (0.25, 0.5, 0.75)
GAMMA = 0.9
REDUCTIONS = ("prune", "merge")


@dataclass
class TrainOptions:
    train_steps: int = 2000
    batch: int = 2
    lr: float = 1e-4
    max_refine_steps: int = 4  # T drawn from {1..max_refine_steps}
    keep_ratios: tuple[float, ...] = KEEP_RATIOS
    lambda_tgt: tuple[float, float, float] = (0.0, 0.1, 0.5)
    seed: int = 0
    checkpoint_every_s: float = 300.0
    val_every: int = 0  # steps between validation runs (0 = never)
    run_steps: int | None = None  # stop this run after so many steps (resume later)
    reduction: str = "prune"  # what the refiner starts from: REDUCTIONS
    config: RefinerConfig = field(default_factory=RefinerConfig)

    def __post_init__(self):
        if self.reduction not in REDUCTIONS:
            raise UsageError(
                f"reduction must be one of {', '.join(REDUCTIONS)}, got {self.reduction!r}"
            )
