"""Backbone families beyond the two presets: a simulated backbone drawn at random per scene.

The refiner's training data must not be one backbone's habits. The ``varied`` family draws,
from each scene's seed, every knob of :class:`BackboneStyle` from a wide range (Gaussian
scale rule, opacity distribution, second-layer rule, depth-error model), the SH degree
from {0, 1, 3}, whether the brief fit runs, and writes the rows in a random order (a file
not in grid order). The draws come from their own random stream, so the room, cameras and
backbone noise of a seed are those of the preset family's scene of the same seed. The
``wide`` family draws the backbone the same way and the room, its textures and lighting from
:data:`~phgs_cli.synth.scene.ROOM_WIDE` (halls and box rooms, dim and bright, tinted light,
patterns from fine to coarse).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from phgs_cli.gaussians import GaussianSet
from phgs_cli.synth.backbone import BackboneStyle

FAMILIES = ("preset", "varied", "wide")
# The families whose backbone is drawn per seed (Flash3D layout only).
DRAWN_FAMILIES = ("varied", "wide")
SH_DEGREES = (0, 1, 3)


@dataclass(frozen=True)
class FamilyDraw:
    """What the ``varied`` family drew for one scene."""

    style: BackboneStyle
    sh_degree: int
    fitted: bool
    shuffled: bool

    def info(self) -> dict:
        return {"style": asdict(self.style), "sh_degree": self.sh_degree,
                "fitted": self.fitted, "shuffled": self.shuffled}  # fmt: skip


def draw_family(rng: np.random.Generator) -> FamilyDraw:
    """One scene's backbone of the ``varied`` family."""
    u = rng.uniform
    style = BackboneStyle(
        depth_scale_sigma=u(0.02, 0.2),
        depth_field_amp=u(0.05, 0.5),
        depth_field_cells=u(20.0, 120.0),
        depth_jitter=u(0.0, 0.04),
        depth_edge_blur=u(0.0, 2.0),
        scale_factor0=u(0.8, 2.6),
        scale_factor1=u(1.0, 3.2),
        normal_thickness=u(0.05, 0.4),
        rotation_noise=u(0.0, 0.2),
        opacity0=(u(1.5, 6.0), u(0.3, 2.0)),
        opacity0_pad=(u(0.0, 3.5), u(0.5, 2.0)),
        opacity1=(u(-2.5, 1.0), u(0.5, 2.5)),
        opacity1_empty=(u(-3.0, 0.5), u(0.5, 2.0)),
        empty_offset=(1.002, u(1.01, 1.1)),
        colour1_blur=u(1.0, 8.0),
        colour1_mix=u(0.2, 0.95),
        sh_noise=(u(0.0, 0.05), u(0.0, 0.08)),
    )
    return FamilyDraw(
        style=style,
        sh_degree=int(rng.choice(SH_DEGREES)),
        fitted=bool(rng.random() < 0.5),
        shuffled=bool(rng.random() < 0.75),
    )


def apply_family(gs: GaussianSet, draw: FamilyDraw, rng: np.random.Generator) -> GaussianSet:
    """``gs`` (degree-1 or degree-0 SH, grid order) with the draw's SH degree and row order.

    Bands above degree 1 get small random coefficients falling with the band, as a
    trained backbone's view-dependent residue would.
    """
    n = len(gs)
    if draw.sh_degree == 0:
        gs = gs.with_sh_degree(0)
    elif draw.sh_degree == 3:
        have = gs.sh_rest.shape[1]
        extra = rng.normal(0.0, 1.0, (n, 15 - have, 3)).astype(np.float32)
        band = np.repeat([1, 2, 3], [3, 5, 7])[have:]
        extra *= (0.03 / band).astype(np.float32)[None, :, None]
        gs = replace(gs, sh_rest=np.concatenate([gs.sh_rest, extra], axis=1))
    if draw.shuffled:
        gs = gs.subset(rng.permutation(n))
    return gs
