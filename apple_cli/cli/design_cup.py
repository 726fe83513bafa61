"""``apple-suction design-cup [MEASUREMENTS.csv] -o OUT``: size a suction cup for a set of apples."""

from __future__ import annotations

from pathlib import Path

import click

from apple_cli.cli.options import (FiniteFloatRange, list_option_command, motion_options, output_dir_option,
                                  require_lip, warn)
from apple_cli.cup import (DEFAULT_DENSITY_G_CM3, NoAppleMeasured, density_problem, design_cup, design_report,
                           plot_contact_areas, read_measurements, size_problem, vacuum_problem)
from apple_cli.fileio import write_json, write_text


@list_option_command("design-cup", "--vacuum-mpa", "--curvature-mm",
                     short_help="Size the cup's port and lip for a set of apples.")
@click.argument("measurements", required=False, type=click.Path())
@output_dir_option
@click.option("--vacuum-mpa", multiple=True, type=FiniteFloatRange(min=0, min_open=True), default=(0.04, 0.06),
              show_default=True,
              help="Vacuum level(s) under the cup to size the port for (at most the atmosphere's 0.101325 MPa).")
@motion_options
@click.option("--rim-diameter-mm", default=30.0, show_default=True, type=FiniteFloatRange(min=0, min_open=True),
              help="Outer rim diameter D_s.")
@click.option("--curvature-mm", multiple=True, type=FiniteFloatRange(min=0, min_open=True),
              default=(25.0, 30.0, 35.0), show_default=True, help="Candidate lip curvature radii R_vs (each at least half the rim diameter).")
@click.option("--max-weight-g", type=FiniteFloatRange(min=0, min_open=True), default=None,
              help="Size for this weight instead of the heaviest measured apple.")
@click.option("--min-radius-mm", type=FiniteFloatRange(min=0, min_open=True), default=None,
              help="Choose the curvature for this radius instead of the smallest measured one.")
@click.option("--density-g-cm3", default=None, type=FiniteFloatRange(min=0, min_open=True),
              help=f"Density for weights estimated from diameters.  [default: {DEFAULT_DENSITY_G_CM3:g}]")
@click.option("--paper-equations", is_flag=True, help="Contact areas by the paper's literal Eq. 3.")
def command(measurements, output, vacuum_mpa, safety, accel, rim_diameter_mm, curvature_mm, max_weight_g,
            min_radius_mm, density_g_cm3, paper_equations):
    """Port diameter from F = P A, lip curvature and contact areas for the apples in
    MEASUREMENTS: a CSV (weight_g / diameter_mm / height_mm / radius_mm columns, or a caliper
    table) or a detect output folder (sizes measured from the clouds); without it, the paper's
    Table 1 extremes.

    Writes OUT/cup_design.json, OUT/cup_design.md and OUT/contact_area.png."""
    require_lip(curvature_mm, rim_diameter_mm, "--curvature-mm, --rim-diameter-mm")
    given_density = density_g_cm3
    density_g_cm3 = DEFAULT_DENSITY_G_CM3 if density_g_cm3 is None else density_g_cm3
    problems = [("--vacuum-mpa", vacuum_problem(vacuum_mpa)), ("--density-g-cm3", density_problem(density_g_cm3))]
    problems += [(flag, size_problem(name, value)) for flag, name, value in
                 (("--max-weight-g", "weight_g", max_weight_g), ("--min-radius-mm", "radius_mm", min_radius_mm))
                 if value is not None]
    for flag, problem in problems:
        if problem:
            raise click.UsageError(f"{flag}: {problem}")
    try:
        apples = read_measurements(measurements, density_g_cm3) if measurements else None
    except NoAppleMeasured as exc:  # the flags give all a cup is sized for (make run on recordings without apples)
        if max_weight_g is None or min_radius_mm is None:
            raise
        apples = exc.measurements
        warn(f"{measurements}: {apples.notes[0]}: sized for --max-weight-g and --min-radius-mm alone")
    if given_density is not None and (apples is None or not apples.weight_estimated.any()):
        why = "every weight was measured" if apples is not None else "without measurements the paper's weights are used"
        warn(f"--density-g-cm3 {given_density:g} did nothing: {why}")
    design = design_cup(apples, vacuum_mpa, safety, accel, rim_diameter_mm, curvature_mm, max_weight_g,
                        min_radius_mm, paper_equations)
    out = Path(output)
    write_json(out / "cup_design.json", design.as_dict())
    write_text(out / "cup_design.md", design_report(design))
    plot_contact_areas(design, out / "contact_area.png")
    rec = design.recommended
    ports = ", ".join(f"{p['diameter_mm']:.2f} mm at {p['vacuum_mpa']:g} MPa" for p in design.ports)
    click.echo(f"port {ports}; recommended d_s {rec['port_diameter_mm']:g} mm, D_s {rec['rim_diameter_mm']:g} mm, "
               f"R_vs {rec['curvature_radius_mm']:g} mm -> {output}")
