"""The ``apple-suction`` command line: one module per subcommand, each a thin layer over
library calls. Errors of the toolkit (:class:`AppleSuctionError`) end in one ``Error: ...``
line and exit status 1; ``--debug`` shows the traceback instead."""

from __future__ import annotations

import os
import sys

import click

from apple_cli import __version__
from apple_cli.errors import AppleSuctionError, one_line


# the subcommands, in help order; each lives in apple_cli/cli/<name with _>.py and is imported
# only when it runs (or for --help), so `regions` does not pay for torch
COMMANDS = ("info", "synth", "detect", "evaluate-detect", "regions", "evaluate-regions", "design-cup",
            "fit-force", "train-detector", "evaluate-detector", "report", "export-mcap", "reindex")


class _Group(click.Group):
    """Loads subcommands lazily; turns toolkit errors, running out of memory and system errors
    into ``Error: ...`` and exit 1 (usage errors stay exit 2); output whose reader has gone ends
    quietly with 141."""

    def list_commands(self, ctx):
        return list(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        import importlib

        return importlib.import_module(f"apple_cli.cli.{name.replace('-', '_')}").command

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except BrokenPipeError:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            # the reader of the output went away (`| head`): stop quietly, as a shell tool killed
            # by SIGPIPE does, and keep the exit's flush of stdout from failing again
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            sys.exit(141)
        except (AppleSuctionError, MemoryError, OSError) as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            click.echo(f"Error: {_user_message(exc)}", err=True)
            sys.exit(1)
        except KeyboardInterrupt:
            click.echo("Error: interrupted", err=True)
            sys.exit(130)


def _user_message(exc: BaseException) -> str:
    """The message of an error the user can act on. Running out of memory (an input too large
    for this machine) and the system refusing a file (no permission, a full disk, an I/O error)
    are not bugs either, and their tracebacks help no one. A message that a library wrote over
    several lines is joined into one."""
    if isinstance(exc, MemoryError):
        return f"out of memory ({one_line(exc) or 'an allocation failed'})"
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.filename}: {exc.strerror}" if exc.filename else exc.strerror
    return one_line(exc) or type(exc).__name__


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="apple-suction")
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
@click.pass_context
def cli(ctx, debug):
    """Pick apples with a vacuum cup: RealSense recordings in, suction regions, pick poses and
    cup designs out. Lengths in flags are millimetres; coordinates in files are metres in the
    camera's optical frame (x right, y down, z forward)."""
    from apple_cli.batch import keep_heap_warm

    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    keep_heap_warm()


def main() -> None:
    """Console-script entry point."""
    cli(obj={})
