"""``apple-suction fit-force DATA -o OUT``: fit suction force against vacuum."""

from __future__ import annotations

from pathlib import Path

import click

from apple_cli.cli.options import FiniteFloatRange, motion_options, output_dir_option, warn
from apple_cli.cup import size_problem
from apple_cli.fileio import write_json, write_text
from apple_cli.force import (FORCE_UNIT_NAMES, UNIT_NAMES, ambient_problem, fit_force, fit_notes, force_report,
                             hold_summary, misplaced_force_settings, misplaced_problem, plot_force, read_force_data)


@click.command("fit-force", short_help="Fit suction force against vacuum from pull tests.")
@click.argument("data", type=click.Path())
@output_dir_option
@click.option("--group-by", multiple=True, metavar="COL", help="CSV column(s) forming the groups (repeat).")
@click.option("--pressure-col", default=None, help="CSV pressure column (default: first named pressure*).")
@click.option("--force-col", default=None, help="CSV force column (default: first named force*).")
@click.option("--pressure-topic", default=None, help="Recording: the pressure topic (found when omitted).")
@click.option("--force-topic", default=None, help="Recording: the force topic (found when omitted).")
@click.option("--pressure-unit", type=click.Choice(list(UNIT_NAMES.values()), case_sensitive=False), default=None,
              help="Unit of the pressure readings (CSV default: from the column name, else MPa).")
@click.option("--force-unit", type=click.Choice(list(FORCE_UNIT_NAMES.values()), case_sensitive=False), default=None,
              help="Unit of the force readings (default: from a CSV column's name, such as force_kgf, else N).")
@click.option("--absolute/--gauge", default=None,
              help="Readings are absolute pressure (vacuum = ambient - p), or gauge vacuum. Default: absolute for "
                   "sensor_msgs/FluidPressure (so the message defines it), gauge for CSV and Float topics.")
@click.option("--ambient-kpa", default=None, type=FiniteFloatRange(min=0, min_open=True),
              help="Ambient pressure for absolute readings (30-110 kPa: the atmosphere on the ground; default "
                   "101.325).")
@click.option("--force-axis", type=click.Choice(["x", "y", "z", "norm"]), default=None,
              help="Recording: the wrench component used as the pull force (default: z).")
@click.option("--mass-g", type=FiniteFloatRange(min=0, min_open=True), default=None,
              help="Also give the vacuum needed to hold an apple of this mass.")
@motion_options
def command(data, output, group_by, pressure_col, force_col, pressure_topic, force_topic, pressure_unit,
            force_unit, absolute, ambient_kpa, force_axis, mass_g, safety, accel):
    """Fit F = max(0, a p + b) per group to a pull-test CSV or a bag/MCAP with pressure and
    force topics; compare groups.

    Writes OUT/force_fit.json, OUT/force_fit.md, OUT/force_fit.png and OUT/force_box.png."""
    problems = [("--ambient-kpa", ambient_problem(ambient_kpa) if ambient_kpa is not None else None),
                ("--mass-g", size_problem("weight_g", mass_g) if mass_g is not None else None)]
    for flag, problem in problems:
        if problem:
            raise click.UsageError(f"{flag}: {problem}")
    settings = {"pressure_col": pressure_col, "force_col": force_col, "group_by": group_by,
                "pressure_topic": pressure_topic, "force_topic": force_topic, "force_axis": force_axis}
    wrong = misplaced_force_settings(data, **settings)
    if wrong:  # the flags of a table for a recording, or the other way round: they would do nothing
        raise click.UsageError(misplaced_problem(data, ["--" + k.replace("_", "-") for k in wrong]))
    samples = read_force_data(data, **settings, pressure_unit=pressure_unit, absolute=absolute,
                              ambient_kpa=ambient_kpa, force_unit=force_unit)
    doc, fits = fit_force(samples, mass_g, accel, safety)
    out = Path(output)
    write_json(out / "force_fit.json", doc)
    write_text(out / "force_fit.md", force_report(doc))
    plot_force(samples, fits, out / "force_fit.png", out / "force_box.png")
    for f in fits:
        click.echo(f"{f.group}: F = {f.slope:.2f} p {f.intercept:+.3f} N (R^2 {f.r2:.4f}, n {f.n})")
    if "hold" in doc:
        click.echo(hold_summary(doc["hold"]))
    unused = [] if ambient_kpa is None or samples.absolute else [
        f"--ambient-kpa {ambient_kpa:g} did nothing: the readings were taken as gauge vacuum (give --absolute if "
        "they are absolute pressures)"]
    for note in unused + samples.warnings + fit_notes(fits, samples.absolute, samples.pull_axis):
        warn(note)

