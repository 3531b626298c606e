"""Make the bundled example scene ``examples/room/`` with the benchmark generator.

One procedural room (seed 90000, outside the train/val/test seed ranges) at 64x96, with the
simulated Flash3D-like backbone (32-px padded grid, K=2, layer-major, SH degree 1) and four
ray-cast target views with cameras: the same generator as ``phgs synth``, at a size small
enough to ship. Run ``python examples/make_example.py`` to regenerate it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from phgs_cli.synth.generate import generate_scene

SEED = 90_000
SIZE = (64, 96)


def main(out: Path) -> None:
    meta = generate_scene(out, SEED, "flash3d", SIZE, force=True)
    print(f"wrote {out} ({meta['gaussians']} Gaussians)")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent / "room")
