"""The ``phgs`` Typer app. Each command lives in its own module, imported only when run."""

from __future__ import annotations

import importlib
from dataclasses import dataclass

import typer
from typer.core import TyperGroup
from typer.models import CommandInfo

from phgs_cli import __version__

# Registration list: command name -> (module, function). One module per command.
COMMANDS = {
    "compact": ("phgs_cli.cli.compact", "compact"),
    "stats": ("phgs_cli.cli.stats", "stats"),
    "render": ("phgs_cli.cli.render", "render"),
    "eval": ("phgs_cli.cli.eval", "eval_cmd"),
    "synth": ("phgs_cli.cli.synth", "synth"),
    "train": ("phgs_cli.cli.train", "train"),
}


class LazyGroup(TyperGroup):
    """Builds a command from its module on first use, so ``phgs stats`` does not pay for
    importing the option tables (and their libraries) of every other command."""

    def list_commands(self, ctx) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx, cmd_name: str):
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            module, attr = COMMANDS[cmd_name]
            callback = getattr(importlib.import_module(module), attr)
            info = CommandInfo(name=cmd_name, callback=callback, no_args_is_help=True)
            self.commands[cmd_name] = typer.main.get_command_from_info(
                info, pretty_exceptions_short=True, rich_markup_mode=app.rich_markup_mode
            )
        return self.commands.get(cmd_name)


app = typer.Typer(
    name="phgs",
    cls=LazyGroup,
    help="Compact the dense 3D Gaussian Splatting scenes of single-view feed-forward models.",
    no_args_is_help=True,
    # --install-completion / --show-completion: Typer's shell completion for bash, zsh, fish.
    add_completion=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


@dataclass
class Session:
    """What the root options say about the whole run: :func:`phgs_cli.cli.main` passes one as
    the context's ``obj`` and reads it once the command has ended, however it ended."""

    debug: bool = False


def _version(value: bool) -> None:
    if value:
        typer.echo(f"phgs {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    ctx: typer.Context,
    debug: bool = typer.Option(
        False, "--debug", help="Show tracebacks for errors (before the command: phgs --debug ...)."
    ),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """phgs: prune and refine feed-forward Gaussian scenes (PhGS)."""
    if isinstance(ctx.obj, Session):
        ctx.obj.debug = debug
