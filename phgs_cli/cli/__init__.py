"""Command-line interface. The only package that imports typer and rich."""

from __future__ import annotations

import sys


def _return_freed_memory() -> None:
    """Make glibc give large freed blocks back to the OS at once.

    Its default mmap threshold grows to the size of the first large block freed, after which
    every [N]-sized numpy temporary comes from the heap and is kept: peak RSS then counts
    temporaries long dead. A fixed 1 MiB threshold keeps the peak at the live data
    (about 5% of a compact run). No-op where glibc is absent.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 1 << 20)  # M_MMAP_THRESHOLD
    except (OSError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    """Run ``phgs``: known errors become one stderr line and an exit code, no traceback.

    Exit codes: 0 ok, 1 failed input, 2 usage error, 130 interrupted.
    """
    _return_freed_memory()
    import typer

    from phgs_cli.cli.app import app
    from phgs_cli.errors import PhgsError, UsageError

    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    try:
        rv = app(args=args, prog_name="phgs", standalone_mode=False)
    except PhgsError as exc:
        if debug:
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
        sys.exit(code)
    return code
