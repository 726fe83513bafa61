"""``apple-suction report OUT... -o DIR``: summary and figures across a batch."""

from __future__ import annotations

import click

from apple_cli.cli.options import own_output_folder, warn
from apple_cli.report import write_report


@click.command("report", short_help="Summarise the stages' outputs, with figures.")
@click.argument("outputs", nargs=-1, required=True, type=click.Path())
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False), callback=own_output_folder,
              help="Report folder.")
@click.option("--no-figures", is_flag=True, help="Only summary.md and summary.csv.")
def command(outputs, output, no_figures):
    """Summarise detect, regions, design-cup and fit-force output folders: DIR/summary.md,
    DIR/summary.csv (one row per recording: apples per frame, sizes, suitable fraction, pick
    status, the median depth noise the regions' fits read) and DIR/figures/<recording>.png."""
    res = write_report(outputs, output, figures=not no_figures, log=warn)
    recordings = sum(r["apples"] is not None for r in res["rows"])
    alone = len(res["rows"]) - recordings
    click.echo(f"{recordings} recording(s){f', {alone} regions-only row(s)' if alone else ''}, "
               f"{len(res['figures'])} figure(s) -> {output}")
