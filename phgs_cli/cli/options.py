"""Option types shared by several commands."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON document on stdout.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No human output on stderr.")]
ForceOpt = Annotated[bool, typer.Option("--force", "-f", help="Overwrite an existing output.")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Random seed (results are deterministic).")]
CameraOpt = Annotated[
    Path | None,
    typer.Option(
        "--camera",
        "-c",
        help="Camera JSON with width, height, fx, fy, cx, cy (and optionally "
        "world_to_camera); default: the camera embedded in the file (SHARP) or its "
        "NAME.camera.json sidecar.",
    ),
]
