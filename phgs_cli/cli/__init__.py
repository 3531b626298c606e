"""Command-line interface. The only package that imports typer and rich."""

from __future__ import annotations

import contextlib
import os
import sys


def main(argv: list[str] | None = None) -> int:
    """Run ``phgs``: known errors become one stderr line and an exit code, no traceback.

    Exit codes: 0 ok, 1 failed input, 2 usage error, 130 interrupted.
    """
    import typer

    from phgs_cli.cli.app import Session, app
    from phgs_cli.errors import PhgsError, UsageError
    from phgs_cli.io.atomic import install_signal_cleanup

    args = list(sys.argv[1:] if argv is None else argv)
    session = Session()  # the root callback records --debug in it
    if argv is None:
        install_signal_cleanup()
    try:
        rv = app(args=args, prog_name="phgs", standalone_mode=False, obj=session)
    except BrokenPipeError:
        # The reader of stdout went away (``phgs stats --json | head -c 10``): nothing
        # left to tell anyone, and no second error when the interpreter flushes stdout.
        from phgs_cli.cli.console import silence_stdout

        silence_stdout()
        code = 1
    except PhgsError as exc:
        if session.debug:
            raise
        sys.stderr.write(f"phgs: {exc}\n")
        code = 2 if isinstance(exc, UsageError) else 1
    except typer.Exit as exc:
        code = exc.exit_code
    except typer.TyperException as exc:
        # Usage errors (Typer vendors click since 0.29; its exceptions derive from this).
        if hasattr(exc, "show"):
            exc.show()
        else:
            sys.stderr.write(f"phgs: {exc.format_message()}\n")
        code = exc.exit_code
    except (KeyboardInterrupt, typer.Abort):
        sys.stderr.write("phgs: interrupted\n")
        code = 130
    else:
        code = rv if isinstance(rv, int) else 0
    if argv is None:
        # A real process: skip the interpreter's teardown, which is slow once torch
        # and numba are loaded. Every output file is closed and renamed by now.
        try:
            sys.stdout.flush()
        except OSError:
            pass  # already reported where the write failed
        with contextlib.suppress(OSError):
            sys.stderr.flush()
        os._exit(code)
    return code
