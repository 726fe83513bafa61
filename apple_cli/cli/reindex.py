"""``apple-suction reindex BAG -o FIXED.bag``: recover an interrupted or cut-off ROS1 bag."""

from __future__ import annotations

from pathlib import Path

import click

from apple_cli.cli.options import progress
from apple_cli.recordings.ros1_reindex import reindex_bag


@click.command("reindex")
@click.argument("bag", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="The .bag file to write.")
def command(bag, output):
    """Recover a ROS1 bag (a librealsense .bag included) whose recorder stopped before writing
    the index, or a copy cut short: every complete message is written to a new, indexed bag
    that info and detect read. The input is never changed."""
    size = Path(bag).stat().st_size if Path(bag).is_file() else 0
    with progress(None, "reindex", length=size) as bar:
        r = reindex_bag(bag, output, on_chunk=lambda pos: bar.update(pos - bar.pos))
    state = "was readable already" if r.was_indexed else "had no usable index"
    lost = f", {r.lost_bytes:,} bytes at the end lost" if r.lost_bytes else ""
    part = " and part of a cut-off one" if r.partial_chunk else ""
    click.echo(f"{bag} {state}: {r.messages} messages on {r.connections} connections from {r.chunks} whole "
               f"chunk(s){part}{lost} -> {output}")
