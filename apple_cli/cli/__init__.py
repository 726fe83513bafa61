"""The ``apple-suction`` command line: one module per subcommand, each a thin layer over
library calls. Errors of the toolkit (:class:`AppleSuctionError`) end in one ``Error: ...``
line and exit status 1; ``--debug`` shows the traceback instead."""

from __future__ import annotations

import sys

import click

from apple_cli import __version__
from apple_cli.errors import AppleSuctionError


class _Group(click.Group):
    """Turns toolkit errors into ``Error: ...`` and exit 1 (usage errors stay exit 2)."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except AppleSuctionError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            click.echo(f"Error: {exc}", err=True)
            sys.exit(1)
        except KeyboardInterrupt:
            click.echo("Error: interrupted", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="apple-suction")
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
@click.pass_context
def cli(ctx, debug):
    """Pick apples with a vacuum cup: RealSense recordings in, suction regions, pick poses and
    cup designs out. Lengths in flags are millimetres; coordinates in files are metres in the
    camera's optical frame (x right, y down, z forward)."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


def _register() -> None:
    from apple_cli.cli import (design_cup, detect, evaluate_detect, evaluate_detector, evaluate_regions, export_mcap,
                               fit_force, info, regions, report, synth, train_detector)

    for mod in (info, synth, detect, evaluate_detect, regions, evaluate_regions, design_cup, fit_force,
                train_detector, evaluate_detector, report, export_mcap):
        cli.add_command(mod.command)


_register()


def main() -> None:
    """Console-script entry point."""
    cli(obj={})
