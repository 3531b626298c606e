"""The ``phgs`` Typer app. Each command lives in its own module and is registered below."""

from __future__ import annotations

import typer

from phgs_cli import __version__

app = typer.Typer(
    name="phgs",
    help="Compact the dense 3D Gaussian Splatting scenes of single-view feed-forward models.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"phgs {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks for errors."),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """phgs: prune and refine feed-forward Gaussian scenes (PhGS)."""


# Registration list: one line per command module (import is cheap: no torch at import time).
from phgs_cli.cli import compact as _compact  # noqa: E402
from phgs_cli.cli import stats as _stats  # noqa: E402

app.command("compact", no_args_is_help=True)(_compact.compact)
app.command("stats", no_args_is_help=True)(_stats.stats)

from phgs_cli.cli import train as _train  # noqa: E402

app.command("train", no_args_is_help=True)(_train.train)

from phgs_cli.cli import eval as _eval  # noqa: E402
from phgs_cli.cli import synth as _synth  # noqa: E402

app.command("synth", no_args_is_help=True)(_synth.synth)
app.command("eval", no_args_is_help=True)(_eval.eval_cmd)

from phgs_cli.cli import render as _render  # noqa: E402

app.command("render", no_args_is_help=True)(_render.render)
