"""Option types shared by several commands, each also built for a command's help panel."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

CAMERA_HELP = (
    "Camera JSON with width, height, fx, fy, cx, cy (and optionally world_to_camera); default: "
    "the camera embedded in the file (SHARP) or its NAME.camera.json sidecar."
)


def json_option(panel: str | None = None):
    return Annotated[
        bool,
        typer.Option("--json", help="Print one JSON document on stdout.", rich_help_panel=panel),
    ]


def quiet_option(panel: str | None = None):
    return Annotated[
        bool,
        typer.Option("--quiet", "-q", help="No human output on stderr.", rich_help_panel=panel),
    ]


def force_option(panel: str | None = None):
    return Annotated[
        bool,
        typer.Option("--force", "-f", help="Overwrite an existing output.", rich_help_panel=panel),
    ]


def seed_option(panel: str | None = None):
    return Annotated[
        int,
        typer.Option(
            "--seed", help="Random seed (results are deterministic).", rich_help_panel=panel
        ),
    ]


def camera_option(panel: str | None = None):
    return Annotated[
        Path | None, typer.Option("--camera", "-c", help=CAMERA_HELP, rich_help_panel=panel)
    ]


JsonOpt = json_option()
QuietOpt = quiet_option()
ForceOpt = force_option()
SeedOpt = seed_option()
