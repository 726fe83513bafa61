"""design-cup and fit-force against the paper's numbers, hand-computed areas and real pull tests."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from apple_cli.cli import cli
from apple_cli.cup import CupError, contact, design_cup, port_diameter_mm, read_measurements
from apple_cli.force import (ForceData, ForceError, falling_force_notes, fit_force, fit_hinge, read_force_recording,
                              read_force_table)
from apple_cli.tables import csv_dialect
from conftest import real

PULL_TEST = Path(__file__).resolve().parents[1] / "sample_data" / "pull_test.csv"


def test_paper_table1_extremes_give_paper_port_diameters(tmp_path):
    csv = tmp_path / "table1.csv"
    csv.write_text("weight_g,diameter_mm,height_mm,radius_mm\n87.86,57.32,39.65,26.5\n319.90,94.48,93.62,47.5\n")
    d = design_cup(read_measurements(csv))
    by = {p["vacuum_mpa"]: p["diameter_mm"] for p in d.ports}
    assert by[0.04] == pytest.approx(9.98, abs=0.05)
    assert by[0.06] == pytest.approx(8.16, abs=0.05)
    assert d.recommended == {**d.recommended, "port_diameter_mm": 10.0, "rim_diameter_mm": 30.0,
                             "curvature_radius_mm": 25.0}
    # the heaviest apple: 3.14 N at 0.04 MPa on the port alone, 28 N on the rim
    assert port_diameter_mm(319.90, 0.04, accel=9.80665) == pytest.approx(9.98 * math.sqrt(2), abs=0.08)


def test_contact_areas_by_hand():
    # R = 40 mm on R_vs = 25 mm: rim seal, ring radius 15 mm
    c = contact(40.0, 25.0, 10.0, 30.0)
    assert c.seal == "rim"
    assert c.sectional_area_mm2 == pytest.approx(math.pi * 15 ** 2)
    assert c.cap_area_mm2 == pytest.approx(2 * math.pi * 40 ** 2 * (1 - math.sqrt(1 - (15 / 40) ** 2)))
    assert c.cap_area_mm2 == pytest.approx(733.63, abs=0.01)
    # R = 20 mm: more curved than the lip, seals on the 10 mm port
    c = contact(20.0, 25.0, 10.0, 30.0)
    assert c.seal == "port"
    assert c.sectional_area_mm2 == pytest.approx(78.54, abs=0.01)
    assert c.cap_area_mm2 == pytest.approx(79.81, abs=0.01)
    assert c.hold_force_n(0.04) == pytest.approx(3.1416, abs=1e-3)
    # the paper's literal Eq. 3: diameters as radii, switch at R_vs / 2
    lit = contact(20.0, 25.0, 10.0, 30.0, paper_equations=True)
    assert lit.seal == "none" and math.isnan(lit.sectional_area_mm2)  # D_s = 30 > R: no ring
    lit = contact(10.0, 25.0, 5.0, 30.0, paper_equations=True)
    assert lit.seal == "port" and lit.sectional_area_mm2 == pytest.approx(math.pi * 25)
    # a ring wider than the ball cannot seal
    assert contact(12.0, 25.0, 10.0, 30.0).seal == "port"
    assert contact(4.0, 25.0, 10.0, 30.0).seal == "none"


def test_size_columns_in_other_units_are_converted(tmp_path):
    """The paper's Table 1 apples in kg and cm, in lb and inches, or under bracketed units give
    the paper's sizes (before: a weight_kg column was passed over and the weights estimated
    from the diameter; a diameter_cm table alone was refused)."""
    from apple_cli.cup import size_column

    grams, mm = [87.86, 319.90], [57.32, 94.48]
    for header, wf, df in (("weight_kg,diameter_cm", 1000.0, 10.0), ("Weight (lb),Diameter (in)", 453.59237, 25.4),
                           ("mass [oz],diam [m]", 28.349523125, 1000.0), ("Weight (g),d [mm]", 1.0, 1.0)):
        csv = tmp_path / "t.csv"
        csv.write_text(header + "\n" + "".join(f"{g / wf!r},{d / df!r}\n" for g, d in zip(grams, mm)))
        m = read_measurements(csv)
        np.testing.assert_allclose(m.weight_g, grams, rtol=1e-12)
        np.testing.assert_allclose(m.diameter_mm, mm, rtol=1e-12)
        assert not m.weight_estimated.any()
        assert [n for n in m.notes if " read in " in n] == [
            f"{c} read in {u} ({f:g} {base} each)" for c, (_, u, f), base in
            zip(header.split(","), map(size_column, header.split(",")), ("g", "mm")) if f != 1.0]
    assert size_column("dm") is None and size_column("height_ft") is None  # decimetres, feet: not read
    assert size_column("fitted_radius_mm") == ("radius_mm", "mm", 1.0)
    csv.write_text("weight_kg,diameter_mm\n150,70\n")  # grams under a kg name
    with pytest.raises(CupError, match=r"weight_kg \(read in kg\) row 2: 150000 g is no apple's"):
        read_measurements(csv)


def test_a_density_that_does_nothing_is_warned_of(tmp_path):
    """--density-g-cm3 only sets weights estimated from diameters: with every weight measured,
    or no measurements at all, it did nothing and looked applied."""
    import json

    weighed = tmp_path / "t.csv"
    weighed.write_text("weight_g,diameter_mm\n150,70\n200,78\n")
    caliper = real("ecopom_caliper_diameters.csv")
    said = {(weighed,): "every weight was measured", (): "without measurements the paper's weights are used",
            (caliper,): None}
    for k, (given, why) in enumerate(said.items()):
        heaviest = []
        for density in ((), ("--density-g-cm3", "0.85")):
            out = tmp_path / f"out{k}{len(heaviest)}"
            r = CliRunner().invoke(cli, ["design-cup", *map(str, given), "-o", str(out), *density])
            assert r.exit_code == 0, r.output
            expected = f"Warning: --density-g-cm3 0.85 did nothing: {why}\n" if density and why else ""
            assert r.stderr == expected, (given, density, r.stderr)
            heaviest.append(json.loads((out / "cup_design.json").read_text())["apples"]["sizing_weight_g"]
                            if given else None)
        if given == (caliper,):  # estimated weights follow the density
            assert heaviest[1] == pytest.approx(heaviest[0] * 0.85 / 0.80)


def test_real_caliper_table_uses_latest_diameter():
    m = read_measurements(real("ecopom_caliper_diameters.csv"))
    assert m.count == 24  # the two tennis-ball reference rows are left out
    assert m.weight_estimated.all()
    assert m.diameter_mm[0] == pytest.approx(79.6)  # apple 7's value on 12/10/2022
    assert m.diameter_mm.min() > 60 and m.diameter_mm.max() < 100


@pytest.mark.parametrize("reader,error,body,msg", [
    (read_measurements, CupError, "weight_g,diameter_mm\n100,-3\n", "must be positive"),
    (read_measurements, CupError, "weight_g,diameter_mm\n100,abc\n", "not a number"),
    # centimetres and kilograms in the millimetre and gram columns: absurd cups, said at once
    (read_measurements, CupError, "diameter_mm\n7.5\n8.1\n",
     r"diameter_mm row 2: 7\.5 mm is no apple's \(20-200 mm\): in cm it would be 75 mm, in inches 190\.5 mm$"),
    (read_measurements, CupError, "weight_g,radius_mm\n250,36\n0.3,35\n",
     r"weight_g row 3: 0\.3 g is no apple's \(5-2000 g\): in kg it would be 300 g, in lb 136\.1 g$"),
    (read_measurements, CupError, "radius_mm\n350\n", r"radius_mm row 2: 350 mm is no apple's \(10-100 mm\); is it in "
                                                       r"another unit\?$"),
    (read_measurements, CupError, "colour,shape\nred,round\n", "no weight_g"),
    (read_measurements, CupError, "", "not a readable CSV"),
    (read_force_table, ForceError, "pressure_mpa,weight\n0.1,3\n", "no force column"),
    (read_force_table, ForceError, "pressure_mpa,force_n\n0.1,abc\n", "not a number"),
    (read_force_table, ForceError, "pressure_mpa,force_z\n0.1,3\n",
     r"force column 'force_z' names no force unit \(N, kN, mN, kgf, gf or lbf: a suffix such as _n, or --force-unit\)"),
    # pandas would take the first column for row labels and read 3.1 as the pressure
    (read_force_table, ForceError, "pressure_mpa,force_n\n0.02,3.1,7\n0.04,6\n",
     "row 2 has more values than the header has names"),
    (read_measurements, CupError, "weight_g;diameter_mm\n200;75;\n150;65;1\n",
     "row 3 has more values than the header has names"),
    # kPa readings in a column without a suffix (taken as MPa): 80 MPa is no suction rig's
    (read_force_table, ForceError, "pressure,force_n\n40,2.0\n80,5.7\n",
     r"the pressure reaches 80 MPa with the readings taken as MPa"),
])
def test_bad_tables(tmp_path, reader, error, body, msg):
    csv = tmp_path / "t.csv"
    csv.write_text(body)
    with pytest.raises(error, match=msg):
        reader(csv)


def spreadsheet_export(text: str, dialect: str) -> str:
    """A comma-separated table as a spreadsheet writes it in another locale."""
    if dialect == "semicolon":   # decimal commas; Excel's UTF-8 export adds a BOM
        return "\ufeff" + "\n".join(";".join(c.replace(".", ",") for c in line.split(","))
                                    for line in text.splitlines()) + "\n"
    return text.replace(",", "\t")


@pytest.mark.parametrize("header,dialect", [
    ("pressure_mpa,force_n", (",", ".")),
    ("pressure_mpa;force_n", (";", ",")),
    ('"vacuum, kPa";"force (N)"', (";", ",")),   # a comma inside quotes is part of a name
    ('"a;b",force_n', (",", ".")),
    ("pressure_mpa\tforce_n", ("\t", ".")),
    ("force_n", (",", ".")),
])
def test_csv_dialect_from_the_header(header, dialect):
    assert csv_dialect(header) == dialect


@pytest.mark.parametrize("dialect", ["semicolon", "tab"])
def test_tables_from_other_locales_read_the_same(tmp_path, dialect):
    pull = (tmp_path / "pull.csv", "object,pressure_mpa,force_n\n" + "".join(
        f"{o},{p},{f:.4f}\n" for o, _, _, p, f in paper_lines()))
    sizes = (tmp_path / "sizes.csv", "weight_g,diameter_mm,height_mm,radius_mm\n87.86,57.32,39.65,26.5\n"
             "319.90,94.48,93.62,47.5\n")
    got = {}
    for (path, text), read in ((pull, lambda f: read_force_table(f, group_by=("object",))),
                               (sizes, read_measurements)):
        path.write_text(text)
        other = path.with_name(f"{dialect}-{path.name}")
        other.write_text(spreadsheet_export(text, dialect), encoding="utf-8")
        got[path.name] = (read(path), read(other))
    plain, local = got["pull.csv"]
    np.testing.assert_array_equal(local.pressure_mpa, plain.pressure_mpa)
    np.testing.assert_array_equal(local.force_n, plain.force_n)
    assert list(local.group) == list(plain.group) and len(plain.force_n) == 150
    plain, local = got["sizes.csv"]
    assert design_cup(local).ports == design_cup(plain).ports
    np.testing.assert_array_equal(local.weight_g, [87.86, 319.90])
    np.testing.assert_array_equal(local.radius_mm, plain.radius_mm)


def test_a_tab_separated_pull_test_named_tsv_is_a_table(tmp_path):
    # spreadsheets and loggers save tab-separated text as .tsv: fit-force took it for a recording
    # ("neither a pull-test table (.csv, .txt) nor a recording")
    from apple_cli.force import read_force_data

    text = "object,pressure_mpa,force_n\n" + "".join(f"{o},{p},{f:.4f}\n" for o, _, _, p, f in paper_lines())
    (tmp_path / "pull.csv").write_text(text)
    (tmp_path / "pull.tsv").write_text(text.replace(",", "\t"))
    plain, tabbed = (read_force_data(tmp_path / name, group_by=("object",)) for name in ("pull.csv", "pull.tsv"))
    np.testing.assert_array_equal(tabbed.force_n, plain.force_n)
    np.testing.assert_array_equal(tabbed.pressure_mpa, plain.pressure_mpa)
    assert list(tabbed.group) == list(plain.group) and len(plain.force_n) == 150
    fits = []
    for name in ("pull.csv", "pull.tsv"):
        res = CliRunner().invoke(cli, ["fit-force", str(tmp_path / name), "-o", str(tmp_path / name[-3:]),
                                       "--group-by", "object"])
        assert res.exit_code == 0, res.output
        fits.append(json.loads((tmp_path / name[-3:] / "force_fit.json").read_text())["groups"])
    assert fits[0] == fits[1]


@pytest.mark.parametrize("ending", [",", ",,", ", "])
def test_a_separator_ending_each_row_reads_as_nothing(tmp_path, ending):
    """Loggers that end every data row, but not the header, with a separator: without care
    pandas shifts each value one column left (the force read as the pressure)."""
    plain = "object,pressure_mpa,force_n\n" + "".join(f"{o},{p},{f:.4f}\n" for o, _, _, p, f in paper_lines())
    sizes = "weight_g,diameter_mm\n87.86,57.32\n319.90,94.48\n"
    for name, text, read in (("pull", plain, lambda f: read_force_table(f, group_by=("object",))),
                             ("sizes", sizes, read_measurements)):
        (tmp_path / f"{name}.csv").write_text(text)
        header, rows = text.split("\n", 1)
        (tmp_path / f"{name}-ended.csv").write_text(header + "\n" + rows.replace("\n", ending + "\n"))
        want, got = read(tmp_path / f"{name}.csv"), read(tmp_path / f"{name}-ended.csv")
        for field in ("pressure_mpa", "force_n", "group") if name == "pull" else ("weight_g", "diameter_mm"):
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
    assert list(got.weight_g) == [87.86, 319.90]


def test_group_labels_are_the_text_written(tmp_path):
    """A numbered trial column with one empty cell: pandas read it as floats, and every group
    became trial=1.0, trial=2.0 and trial=nan in force_fit.json."""
    rows = "".join(f"{t},{p},{150 * p:.3f}\n" for t in ("1", "", "2") for p in (0.02, 0.04, 0.06))
    for body, groups in ((rows, ["trial=(empty)", "trial=1", "trial=2"]),
                         (rows.replace("\n,", "\n3,"), ["trial=1", "trial=2", "trial=3"])):
        (tmp_path / "pull.csv").write_text("trial,pressure_mpa,force_n\n" + body)
        data = read_force_table(tmp_path / "pull.csv", group_by=("trial",))
        assert sorted(set(data.group)) == groups and len(data.group) == 9
        assert any("3 row(s) without a 'trial' value" in n for n in data.notes) == ("trial=(empty)" in groups)
        assert [f["group"] for f in fit_force(data)[0]["groups"]] == groups


def test_design_cup_cli_outputs(tmp_path):
    csv = tmp_path / "m.csv"
    csv.write_text("diameter_mm\n60\n70\n80\n")
    out = tmp_path / "out"
    r = CliRunner().invoke(cli, ["design-cup", str(csv), "-o", str(out), "--vacuum-mpa", "0.05"])
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "cup_design.json").read_text())
    w = 0.8 * 4 / 3 * math.pi * 4.0 ** 3  # the 80 mm apple at 0.8 g/cm^3
    assert doc["ports"][0]["diameter_mm"] == pytest.approx(2 * math.sqrt(w / 1000 * 9.80665 / 0.05 / math.pi))
    assert doc["recommended"]["curvature_radius_mm"] == 25.0
    assert doc["apples"]["count"] == 3
    assert doc["recommended"]["port_diameter_mm"] == 8.0  # 7.3 mm rounded up
    # on the 35 mm cup the 60 mm apple seals on the 8 mm port: 0.05 x 50.3 = 2.51 N > its 0.89 N
    row = [c for c in doc["contact"] if c["cup_curvature_mm"] == 35.0 and c["object_radius_mm"] == 30.0][0]
    assert row["seal"] == "port" and row["hold_force_n"] == pytest.approx(0.05 * math.pi * 16)
    assert all(h["held"] == 3 and h["of"] == 3 for h in doc["holds"])
    assert (out / "contact_area.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| 8 | 30 | 25 |" in (out / "cup_design.md").read_text()
    again = tmp_path / "again"
    CliRunner().invoke(cli, ["design-cup", str(csv), "-o", str(again), "--vacuum-mpa", "0.05"])
    for name in ("cup_design.json", "cup_design.md", "contact_area.png"):
        assert (out / name).read_bytes() == (again / name).read_bytes()


def paper_lines(seed=0, ball=(52.93, -1.7), apple=(49.52, -0.9)):
    """3 cups x 5 sizes x 5 pressures of balls and of apples from the paper's lines."""
    rng = np.random.default_rng(seed)
    rows = []
    for obj, (a, b) in (("ball", ball), ("apple", apple)):
        for cup in (25, 30, 35):
            for size in (30, 50, 70, 90, 100):
                for p in (0.1, 0.2, 0.3, 0.4, 0.5):
                    rows.append((obj, cup, size, p, max(0.0, a * p + b + rng.normal(0, 0.25))))
    return rows


def test_fit_recovers_paper_lines_and_compares_groups(tmp_path):
    csv = tmp_path / "pull.csv"
    csv.write_text("object,cup,diameter_mm,pressure_mpa,force_n\n"
                   + "".join(f"{o},{c},{s},{p},{f:.4f}\n" for o, c, s, p, f in paper_lines()))
    data = read_force_table(csv, group_by=("object",))
    doc, fits = fit_force(data)
    got = {g["group"]: g for g in doc["groups"]}
    for name, (a, b) in (("object=ball", (52.93, -1.7)), ("object=apple", (49.52, -0.9))):
        assert got[name]["slope_n_per_mpa"] == pytest.approx(a, rel=0.03)
        assert got[name]["intercept_n"] == pytest.approx(b, abs=0.3)
        lo, hi = got[name]["ci95"]["slope_n_per_mpa"]
        assert lo < a < hi
        assert got[name]["r2"] > 0.98
    assert got["object=ball"]["threshold_mpa"] == pytest.approx(1.7 / 52.93, abs=0.01)
    different = [c for c in doc["comparisons"] if c["test"] == "F common line"]
    assert different[0]["p_value"] < 1e-3
    # groups drawn from one line: large p-values
    same = read_force_table(csv, group_by=("cup",))
    csv2 = tmp_path / "same.csv"
    csv2.write_text("object,cup,diameter_mm,pressure_mpa,force_n\n" + "".join(
        f"{o},{c},{s},{p},{f:.4f}\n" for o, c, s, p, f in paper_lines(1, apple=(52.93, -1.7))))
    doc2, _ = fit_force(read_force_table(csv2, group_by=("object",)))
    assert min(c["p_value"] for c in doc2["comparisons"]) > 0.05
    assert len({*same.group}) == 3


def test_a_holding_vacuum_outside_the_pull_test_is_said_to_be_extrapolated(tmp_path):
    # the paper's pull tests ran at 0.1-0.5 MPa: its heaviest apple (319.9 g, 3.137 N) is held
    # below that, on each line's extension
    csv = tmp_path / "pull.csv"
    csv.write_text("object,pressure_mpa,force_n\n" + "".join(f"{o},{p},{f:.4f}\n" for o, _, _, p, f in paper_lines()))
    data = read_force_table(csv, group_by=("object",))
    hold = fit_force(data, mass_g=319.9)[0]["hold"]
    assert hold["measured_mpa"] == {"object=apple": [0.1, 0.5], "object=ball": [0.1, 0.5]}
    assert hold["pressure_mpa"]["object=apple"] == pytest.approx((3.137 + 0.9) / 49.52, abs=0.004)
    assert hold["notes"] == [f"group object={o}: {hold['pressure_mpa'][f'object={o}']:.4f} MPa is below the 0.1 to "
                             "0.5 MPa its pull test covered: the fitted line is extrapolated there" for o in ("apple", "ball")]
    # 1 kg (9.8 N) needs about 0.2 MPa on both lines: measured there, nothing to say
    assert fit_force(data, mass_g=1000)[0]["hold"]["notes"] == []
    # 1.5 kg at a safety factor of 2 (29.4 N) needs 0.6 MPa: above
    assert all(" is above the 0.1 to 0.5 MPa " in n for n in fit_force(data, mass_g=1500, safety=2)[0]["hold"]["notes"])
    out = tmp_path / "o"
    r = CliRunner().invoke(cli, ["fit-force", str(csv), "-o", str(out), "--group-by", "object", "--mass-g", "319.9"])
    assert r.exit_code == 0, r.output
    p = hold["pressure_mpa"]
    assert r.stdout.splitlines()[-1] == (f"holding 319.9 g (3.137 N): object=apple {p['object=apple']:.4f} MPa "
                                         f"(extrapolated: measured 0.1 to 0.5 MPa), object=ball "
                                         f"{p['object=ball']:.4f} MPa (extrapolated: measured 0.1 to 0.5 MPa)")
    assert f"Note: {hold['notes'][0]}." in (out / "force_fit.md").read_text()


def test_an_ambient_pressure_in_another_unit_is_refused(tmp_path):
    # the atmosphere in hPa given to --ambient-kpa made every vacuum of the real rig 0.91-0.97 MPa,
    # and the fit's intercept -85 N, without a word
    from apple_cli.force import ambient_problem, to_vacuum_mpa

    assert ambient_problem(101.325) is None and ambient_problem(54.0) is None  # sea level, 5,000 m
    for value, unit in ((1013.25, "hPa"), (0.101325, "MPa"), (14.696, "psi"), (101325, "Pa"), (1.01325, "bar"),
                        (29.92, "inHg"), (760, "Torr")):
        assert ambient_problem(value) == (f"an ambient pressure of {value:g} kPa is no atmosphere's on the ground "
                                          f"(30 to 110 kPa, 101.325 at sea level): in {unit} it would be 101.3 kPa")
        with pytest.raises(ForceError) as err:
            to_vacuum_mpa([50.0], "kPa", absolute=True, ambient_kpa=value)
        assert str(err.value) == ambient_problem(value)
    assert ambient_problem(3.0).endswith("101.325 at sea level)")  # no unit makes it an atmosphere
    assert to_vacuum_mpa([50.0], "kPa", ambient_kpa=1013.25).tolist() == [0.05]  # gauge readings do not use it
    r = CliRunner().invoke(cli, ["fit-force", str(real("velasale_suction_vert_trial_0.bag")), "-o", str(tmp_path / "o"),
                                 "--pressure-unit", "hPa", "--absolute", "--ambient-kpa", "1013.25"])
    assert r.exit_code == 2 and r.output.splitlines()[-1] == f"Error: --ambient-kpa: {ambient_problem(1013.25)}"
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("name,per_newton,unit", [
    ("force_kgf", 1 / 9.80665, "kgf"), ("force_kg", 1 / 9.80665, "kgf"), ("Force (lbf)", 1 / 4.4482216152605, "lbf"),
    ("force_g", 1000 / 9.80665, "gf"), ("force_kn", 1e-3, "kN"), ("force_mN", 1e3, "mN"), ("force_n", 1.0, "N"),
])
def test_a_force_gauge_in_other_units_gives_the_same_line(tmp_path, name, per_newton, unit):
    # force gauges and load cells show kgf, gf or lbf as often as N: such a column was refused
    # ("not in newtons"), and one given by --force-col was read as newtons
    lines = paper_lines()
    csv = tmp_path / "pull.csv"
    csv.write_text(f"object,pressure_mpa,{name}\n" + "".join(f"{o},{p},{f * per_newton!r}\n" for o, _, _, p, f in lines))
    data = read_force_table(csv, group_by=("object",))
    np.testing.assert_allclose(data.force_n, [f for *_, f in lines], rtol=1e-12, atol=1e-12)
    assert data.force_unit == unit and fit_force(data)[0]["force_unit_in"] == unit
    assert any(n.startswith(f"force read in {unit} (x ") for n in data.notes) == (unit != "N")
    # the flag names the unit of a column without one, and overrides a name's
    plain = tmp_path / "plain.csv"
    plain.write_text(csv.read_text().replace(name, "force", 1))
    assert "force unit of 'force' assumed N (its name gives none; use --force-unit)" in read_force_table(plain).notes
    np.testing.assert_allclose(read_force_table(plain, force_unit=unit).force_n, data.force_n, rtol=1e-12)
    np.testing.assert_allclose(read_force_table(csv, force_unit="N").force_n, data.force_n * per_newton, rtol=1e-12)


def test_force_units_from_column_names():
    from apple_cli.force import _force_unit_of

    for name, key in (("force_kgf", "kgf"), ("Force (N)", "n"), ("force [lbf]", "lbf"), ("force N", "n"),
                      ("force_z", ""), ("force (raw)", ""), ("force", None), ("force reading", None),
                      ("Force measured", None), ("force_newtons", "n")):
        assert _force_unit_of(name) == key, name


def test_force_unit_flag(tmp_path):
    csv = tmp_path / "pull.csv"
    csv.write_text("pressure_mpa,force\n" + "".join(f"{p},{f / 9.80665!r}\n" for _, _, _, p, f in paper_lines()))
    r = CliRunner().invoke(cli, ["fit-force", str(csv), "-o", str(tmp_path / "o"), "--force-unit", "kgf"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "o" / "force_fit.json").read_text())["force_unit_in"] == "kgf"
    assert "Warning" not in r.output  # the name gives no unit: nothing to contradict
    # a flag that says another unit than the name: the flag wins, and is said (it was not)
    named = tmp_path / "named.csv"
    named.write_text(csv.read_text().replace("force\n", "force_n\n", 1))
    r = CliRunner().invoke(cli, ["fit-force", str(named), "-o", str(tmp_path / "n"), "--force-unit", "kgf",
                                 "--pressure-unit", "kPa"])
    assert r.exit_code == 0 and "Warning: --force-unit kgf read 'force_n' in kgf, not the N its name gives\n" in r.output \
        and "Warning: --pressure-unit kPa read 'pressure_mpa' in kPa, not the MPa its name gives\n" in r.output, r.output
    assert read_force_table(named, force_unit="n", pressure_unit="MPa").warnings == []
    # a grouping column named twice groups once (it labelled "object=apple, object=apple")
    twice = read_force_table(PULL_TEST, group_by=("object", "object"))
    assert sorted(set(twice.group)) == ["object=apple", "object=ball"]
    r = CliRunner().invoke(cli, ["fit-force", str(csv), "-o", str(tmp_path / "s"), "--force-unit", "stone"])
    assert r.exit_code == 2 and "Invalid value for '--force-unit'" in r.output
    with pytest.raises(ForceError, match=r"unknown force unit 'stone' \(use N, kN, mN, kgf, gf or lbf\)"):
        read_force_table(csv, force_unit="stone")
    # a recording's force too: the real rig's wrench in newtons, read as kgf, is 9.80665 times larger
    bag = real("velasale_suction_vert_trial_0.bag")
    newton = read_force_recording(bag, pressure_unit="hPa", absolute=True)
    kgf = read_force_recording(bag, pressure_unit="hPa", absolute=True, force_unit="kgf")
    np.testing.assert_allclose(kgf.force_n, newton.force_n * 9.80665, rtol=1e-12)
    assert newton.force_unit == "N" and "WrenchStamped, kgf, axis z" in kgf.notes[0]


def test_report_repeats_the_holding_vacuum(tmp_path):
    from apple_cli.force import hold_summary

    out = tmp_path / "force"
    r = CliRunner().invoke(cli, ["fit-force", str(PULL_TEST), "-o", str(out), "--group-by", "object", "--mass-g", "319.9"])
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "force_fit.json").read_text())
    line = hold_summary(doc["hold"])
    assert line.startswith("holding 319.9 g (3.137 N): object=apple 0.0817 MPa (extrapolated: measured 0.1 to 0.5 MPa)")
    assert r.stdout.splitlines()[-1] == line
    r = CliRunner().invoke(cli, ["report", str(out), "-o", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    assert f"- {line}" in (tmp_path / "rep" / "summary.md").read_text()
    # a force_fit.json of 0.2.9, before measured_mpa: the vacuums without marks
    del doc["hold"]["measured_mpa"], doc["hold"]["notes"]
    assert hold_summary(doc["hold"]) == "holding 319.9 g (3.137 N): object=apple 0.0817 MPa, object=ball 0.0912 MPa"
    (out / "force_fit.json").write_text(json.dumps(doc))
    r = CliRunner().invoke(cli, ["report", str(out), "-o", str(tmp_path / "old")])
    assert r.exit_code == 0 and "object=ball 0.0912 MPa" in (tmp_path / "old" / "summary.md").read_text(), r.output


def test_hinge_fit_ignores_the_zero_part():
    p = np.linspace(0, 0.5, 51)
    f = np.maximum(0, 50 * p - 5)  # zero below 0.1 MPa
    fit = fit_hinge(p, f)
    assert fit.slope == pytest.approx(50) and fit.intercept == pytest.approx(-5)
    assert fit.threshold == pytest.approx(0.1)
    assert fit.pressure_for(10.0) == pytest.approx(0.3)


def test_real_pull_test_bag(tmp_path):
    data = read_force_recording(real("velasale_suction_vert_trial_0.bag"), pressure_unit="hPa", absolute=True)
    assert len(data.force_n) == 304
    assert data.pressure_mpa.max() == pytest.approx((1013.25 - 434) / 1e4, abs=0.003)
    doc, _ = fit_force(data, mass_g=200)
    g = doc["groups"][0]
    assert 0.88 < g["r2"] < 0.96
    assert 80 < g["slope_n_per_mpa"] < 95
    assert 0 < doc["hold"]["pressure_mpa"]["all"] < 0.06


def test_the_real_pull_test_recorded_by_ros2_humble_reads_as_the_bag(tmp_path):
    # Humble's `ros2 bag record` writes sqlite3 storage without message definitions: rosbags
    # refused it ("Bag contains no type definitions") and so did fit-force
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from conftest import humble_sqlite3_copy

    bag = real("velasale_suction_vert_trial_0.bag")
    copy = humble_sqlite3_copy(bag, tmp_path / "trial_0", get_typestore(Stores.ROS2_HUMBLE))
    with pytest.raises(Exception, match="no type definitions"):
        AnyReader([copy]).open()
    fits = [fit_force(read_force_recording(rec, pressure_unit="hPa", absolute=True))[0]["groups"][0]
            for rec in (bag, copy)]
    assert fits[1]["n"] == fits[0]["n"] == 304
    assert fits[1]["slope_n_per_mpa"] == pytest.approx(fits[0]["slope_n_per_mpa"], rel=1e-9)
    assert fits[1]["r2"] == pytest.approx(fits[0]["r2"], rel=1e-9)


def test_real_bag_without_pressure_names_what_is_there(tmp_path):
    r = CliRunner().invoke(cli, ["fit-force", str(real("velasale_suction_trial_8.bag")), "-o", str(tmp_path / "o")])
    assert r.exit_code == 1
    assert "no pressure topic" in r.output and "wrench (geometry_msgs/msg/WrenchStamped)" in r.output
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
    # the real rig's readings name the unit they look like: the atmosphere in hPa is among them
    with pytest.raises(ForceError, match=r"carries no unit: give --pressure-unit \(its readings span 433\.9 to 1017; "
                                         r"an absolute sensor in hPa .* --pressure-unit hPa --absolute\)"):
        read_force_recording(real("velasale_suction_vert_trial_0.bag"))
    # the real rig's absolute hPa read as kPa: 1 MPa on a vacuum line, refused rather than fitted
    with pytest.raises(ForceError, match=r"absolute pressure reaches 1\.\d+ MPa with the readings taken as kPa"):
        read_force_recording(real("velasale_suction_vert_trial_0.bag"), pressure_unit="kPa", absolute=True)


def test_fit_force_cli_on_bag(tmp_path):
    out = tmp_path / "o"
    r = CliRunner().invoke(cli, ["fit-force", str(real("velasale_suction_vert_trial_0.bag")), "-o", str(out),
                                 "--pressure-unit", "hPa", "--absolute", "--mass-g", "250"])
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "force_fit.json").read_text())
    assert set(doc["groups"][0]) >= {"group", "slope_n_per_mpa", "intercept_n", "r2", "threshold_mpa", "n", "ci95"}
    for name in ("force_fit.md", "force_fit.png", "force_box.png"):
        assert (out / name).stat().st_size > 100


def test_absolute_readings_taken_as_vacuum_are_flagged(tmp_path):
    # the real rig's absolute hPa without --absolute: the same line mirrored, force falling with "vacuum"
    out = tmp_path / "o"
    r = CliRunner().invoke(cli, ["fit-force", str(real("velasale_suction_vert_trial_0.bag")), "-o",
                                 str(out), "--pressure-unit", "hPa", "--mass-g", "200"])
    assert r.exit_code == 0, r.output
    assert "Warning: group all: the force falls as the vacuum rises (slope -9" in r.stderr
    assert "the readings were taken as vacuum: an absolute-pressure sensor needs --absolute" in r.stderr
    doc = json.loads((out / "force_fit.json").read_text())
    assert doc["groups"][0]["slope_n_per_mpa"] == pytest.approx(-92.99, abs=0.01)
    assert any("force falls as the vacuum rises" in n for n in doc["notes"])
    assert doc["hold"]["pressure_mpa"]["all"] is None
    assert "- all: none (its force does not rise with the vacuum)" in (out / "force_fit.md").read_text()
    # with --absolute the slope is the same magnitude, positive, and nothing is flagged
    doc, fits = fit_force(read_force_recording(real("velasale_suction_vert_trial_0.bag"), pressure_unit="hPa",
                                               absolute=True))
    assert fits[0].slope == pytest.approx(92.99, abs=0.01)
    assert falling_force_notes(fits) == [] and not any("falls" in n for n in doc["notes"])
    # the other way round: vacuum readings taken as absolute pressures; the note names --gauge
    csv = tmp_path / "gauge.csv"
    csv.write_text("vacuum_kpa,force_n\n" + "".join(f"{k},{0.05 * k - 0.5:.3f}\n" for k in range(20, 80, 5)))
    r = CliRunner().invoke(cli, ["fit-force", str(csv), "-o", str(tmp_path / "a"), "--absolute"])
    assert r.exit_code == 0, r.output
    assert ("the force falls as the vacuum rises (slope -50.00 N/MPa); the readings were taken as absolute "
            "pressure: a vacuum (gauge) sensor needs --gauge") in r.stderr
    notes = json.loads((tmp_path / "a" / "force_fit.json").read_text())["notes"]
    assert any("needs --gauge" in n for n in notes) and not any("needs --absolute" in n for n in notes)


def test_a_slope_no_suction_cup_gives_is_flagged(tmp_path):
    """F = a p pulls on a mm^2 (a in N/MPa): the real rig's 92.99 N/MPa is a seal 10.9 mm across.
    A force logged in kN and read as N, or a vacuum logged in kPa under a _pa name, fitted a seal
    hundreds of mm across without a word (or a fraction of a mm)."""
    from apple_cli.force import seal_size_notes

    doc, fits = fit_force(read_force_recording(real("velasale_suction_vert_trial_0.bag"), pressure_unit="hPa",
                                               absolute=True))
    assert 2 * math.sqrt(fits[0].slope / math.pi) == pytest.approx(10.88, abs=0.01) and seal_size_notes(fits) == []
    kpa = range(20, 80, 5)
    for header, scale, unit, slope, across in (("vacuum_kpa,force_n", 1e-3, None, "0.05", "0.252"),
                                               ("vacuum_pa,force_n", 1.0, None, "50000", "252"),
                                               ("vacuum_kpa,force_n", 1e-3, "kn", None, None)):
        csv = tmp_path / "pull.csv"
        csv.write_text(header + "\n" + "".join(f"{k},{(0.05 * k - 0.5) * scale!r}\n" for k in kpa))
        r = CliRunner().invoke(cli, ["fit-force", str(csv), "-o", str(tmp_path / "o"),
                                     *(["--force-unit", unit] if unit else [])])
        assert r.exit_code == 0, r.output
        if slope is None:  # the unit given: F = 50 p - 0.5 N, the flag over the name said
            assert r.stderr == "Warning: --force-unit kN read 'force_n' in kN, not the N its name gives\n" \
                and r.stdout.startswith("all: F = 50.00 p -0.500 N"), r.output
            continue
        said = (f"group all: the force rises {slope} N per MPa, the pull on a seal {across} mm across, no suction "
                "cup's (2-100 mm): is the force or the pressure in another unit (--force-unit, --pressure-unit)?")
        assert r.stderr == f"Warning: {said}\n", r.output
        assert said in json.loads((tmp_path / "o" / "force_fit.json").read_text())["notes"]


def test_a_side_axis_of_the_wrench_is_flagged(tmp_path):
    # the real rig pulls along z; read on x or y the line is noise (R^2 0.18, 0.10), without a word
    from apple_cli.force import pull_axis_note

    bag = real("velasale_suction_vert_trial_0.bag")
    for axis, span in (("x", "1.61"), ("y", "1.26")):
        r = CliRunner().invoke(cli, ["fit-force", str(bag), "-o", str(tmp_path / axis), "--pressure-unit", "hPa",
                                     "--absolute", "--force-axis", axis])
        assert r.exit_code == 0, r.output
        said = (f"the force was read on the wrench's {axis} axis, whose readings span {span} N, while its z axis "
                "spans 6.16 N: if z is the pull axis, give --force-axis z")
        assert r.stderr.splitlines()[0] == f"Warning: {said}"
        if axis == "x":  # its noise falls with the vacuum: the axis is to blame, not the pressure (was: --gauge)
            assert r.stderr.splitlines()[1] == (
                "Warning: group all: the force falls as the vacuum rises (slope -4.42 N/MPa); the force was read on a "
                "side axis of the wrench: give --force-axis z before judging the pressure")
        assert said in json.loads((tmp_path / axis / "force_fit.json").read_text())["notes"]
    for axis in ("z", "norm"):
        assert read_force_recording(bag, pressure_unit="hPa", absolute=True, force_axis=axis).warnings == []
    forces = np.array([[0.0, 0.0, 0.0], [1.0, 0.4, 2.0]])
    assert pull_axis_note(forces, "z") is None and pull_axis_note(forces, "x") is None  # 2.0 is not over twice 1.0
    assert pull_axis_note(forces, "y").startswith("the force was read on the wrench's y axis, whose readings span 0.4")


def fit_line_of_table(tmp_path, header: str, rows) -> dict:
    """fit-force on a table of ``(pressure, force)`` rows, which must fit quietly: its
    force_fit.json, whose one line must be F = 50 p - 0.5 N."""
    csv = tmp_path / "pull.csv"
    csv.write_text(header + "\n" + "".join(f"{p},{f:.3f}\n" for p, f in rows))
    r = CliRunner().invoke(cli, ["fit-force", str(csv), "-o", str(tmp_path / "o")])
    assert r.exit_code == 0 and not r.stderr, r.output
    doc = json.loads((tmp_path / "o" / "force_fit.json").read_text())
    g = doc["groups"][0]
    assert g["slope_n_per_mpa"] == pytest.approx(50) and g["intercept_n"] == pytest.approx(-0.5)
    return doc


def test_negative_gauge_readings_are_vacuum(tmp_path):
    # vacuum sensors show gauge pressure below the atmosphere as negative (-20 to -85 kPa): read
    # as vacuum, the force fell as the "vacuum" rose and the warning named --absolute, which fails
    doc = fit_line_of_table(tmp_path, "pressure_kpa,force_n", [(-k, 0.05 * k - 0.5) for k in range(20, 90, 5)])
    csv = tmp_path / "pull.csv"
    assert doc["notes"] == ["the gauge readings lie below the atmosphere (down to -85 kPa), as a vacuum sensor shows "
                            "them: vacuum taken as -p"]
    # a positive reading up to a tenth of the most negative one is noise about zero: still negated;
    # a larger one, or a positive line, keeps its sign
    from apple_cli.force import to_vacuum_mpa

    said = []
    assert to_vacuum_mpa([0.5, -5.0, -60.0], "kPa", notes=said).tolist() == pytest.approx([-0.0005, 0.005, 0.06])
    assert said and to_vacuum_mpa([7.0, -5.0, -60.0], "kPa").tolist() == pytest.approx([0.007, -0.005, -0.06])
    assert to_vacuum_mpa([-0.5, 20.0, 60.0], "kPa").tolist() == pytest.approx([-0.0005, 0.02, 0.06])
    # the same readings given as absolute: below a perfect vacuum, refused
    r = CliRunner().invoke(cli, ["fit-force", str(csv), "-o", str(tmp_path / "a"), "--absolute"])
    assert r.exit_code == 1 and r.output.splitlines()[-1] == (
        f"Error: {csv}: absolute pressures go down to -85 kPa, below a perfect vacuum: they are gauge readings "
        "(leave out --absolute)")


def test_flags_of_the_other_kind_of_input_are_refused(tmp_path):
    # a table's --group-by given with a recording, or a recording's --force-axis with a table, was
    # dropped without a word: the fit looked grouped, or read on the axis asked for, and was not
    csv, bag = PULL_TEST, real("velasale_suction_vert_trial_0.bag")
    for argv, said in (([str(csv), "--force-axis", "x", "--pressure-topic", "/p"],
                        f"--pressure-topic, --force-axis: for a recording, and {csv} is a table"),
                       ([str(bag), "--pressure-unit", "hPa", "--group-by", "trial", "--force-col", "f"],
                        f"--force-col, --group-by: for a CSV table, and {bag} is a recording")):
        r = CliRunner().invoke(cli, ["fit-force", *argv, "-o", str(tmp_path / "o")])
        assert r.exit_code == 2 and r.output.splitlines()[-1] == f"Error: {said}", r.output
    assert not (tmp_path / "o").exists()
    # an ambient pressure for readings taken as gauge vacuum does nothing: said, the fit as without it
    r = CliRunner().invoke(cli, ["fit-force", str(csv), "-o", str(tmp_path / "g"), "--ambient-kpa", "95"])
    assert r.exit_code == 0 and r.stderr == ("Warning: --ambient-kpa 95 did nothing: the readings were taken as gauge "
                                             "vacuum (give --absolute if they are absolute pressures)\n"), r.output
    r = CliRunner().invoke(cli, ["fit-force", str(bag), "-o", str(tmp_path / "a"), "--pressure-unit", "hPa",
                                 "--absolute", "--ambient-kpa", "100"])
    assert r.exit_code == 0 and not r.stderr and "F = 92.99 p -0.257 N" in r.stdout, r.output
    from apple_cli.force import read_force_data

    with pytest.raises(ForceError, match=r"force_axis: for a recording, and .*pull_test\.csv is a table$"):
        read_force_data(csv, force_axis="z")
    assert read_force_data(csv, group_by=("object",), force_axis=None).group.tolist().count("object=apple") == 75


def test_a_pull_read_as_negative_force_is_the_same_line(tmp_path):
    # a load cell showing tension as negative: read as it was, the force fell with the vacuum and
    # the warning named --absolute, which gave F = 50 p - 4.6 N without a word
    from apple_cli.force import to_pull_force_n

    doc = fit_line_of_table(tmp_path, "vacuum_kpa,force_n", [(k, 0.5 - 0.05 * k) for k in range(20, 90, 5)])
    csv = tmp_path / "pull.csv"
    assert doc["notes"] == ["the 'force_n' readings are negative (down to -3.75 N), as a sensor that shows tension so "
                            "reads a pull: force taken as -F"]
    # now a pressure read the wrong way round is still said to be so
    r = CliRunner().invoke(cli, ["fit-force", str(csv), "-o", str(tmp_path / "a"), "--absolute"])
    assert r.exit_code == 0 and "the force falls as the vacuum rises (slope -50.00 N/MPa)" in r.stderr
    # noise about zero on the other side keeps the flip; a real positive part, or noise alone, does not
    assert to_pull_force_n([0.3, -1.0, -4.0]).tolist() == [-0.3, 1.0, 4.0]
    assert to_pull_force_n([0.5, -1.0, -4.0]).tolist() == [0.5, -1.0, -4.0]
    assert to_pull_force_n([-0.51, 0.2, 5.35]).tolist() == [-0.51, 0.2, 5.35]  # the real rig's z range
    assert to_pull_force_n([-0.04, 0.0]).tolist() == [-0.04, 0.0]
    # a force that never changes (a cup that held nothing, the wrong column) is no pressure read the
    # wrong way round: the warning named --absolute for all zeros
    for value in (0, 2):
        flat = tmp_path / f"flat{value}.csv"
        flat.write_text("vacuum_kpa,force_n\n" + "".join(f"{k},{value}\n" for k in range(20, 60, 10)))
        r = CliRunner().invoke(cli, ["fit-force", str(flat), "-o", str(tmp_path / f"f{value}")])
        assert r.exit_code == 0 and r.stderr == (
            f"Warning: group all: the force stays at {value} N whatever the vacuum: the cup held nothing, or these "
            "are not the pull's readings (check the force column or topic)\n"), r.output


def test_pressure_samples_in_a_pause_of_the_force_topic_are_left_out(tmp_path):
    # the wrench every 5 ms but silent for 1 s: the 20 pressure samples inside that pause were
    # given a force interpolated across it, made up
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from apple_cli.force import force_gaps

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    v3 = T["geometry_msgs/msg/Vector3"]
    hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
    with Writer(tmp_path / "rig", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cp = w.add_connection("/pressure", "std_msgs/msg/Float32", typestore=ts)
        cf = w.add_connection("/wrench", "geometry_msgs/msg/WrenchStamped", typestore=ts)
        messages = [(k * 5_000_000, cf) for k in range(600) if not 200 <= k < 400]  # silent from 1 to 2 s
        messages += [(2_500_000 + k * 50_000_000, cp) for k in range(59)]
        for t, conn in sorted(messages, key=lambda m: m[0]):
            vacuum_kpa = 1 + t / 5e7  # rises 1 kPa every 50 ms
            if conn is cp:
                w.write(cp, t, ts.serialize_cdr(T["std_msgs/msg/Float32"](data=vacuum_kpa), cp.msgtype))
            else:
                wrench = T["geometry_msgs/msg/Wrench"](force=v3(x=0.0, y=0.0, z=0.05 * vacuum_kpa - 0.5),
                                                       torque=v3(x=0.0, y=0.0, z=0.0))
                w.write(cf, t, ts.serialize_cdr(T["geometry_msgs/msg/WrenchStamped"](header=hdr, wrench=wrench),
                                                cf.msgtype))
    data = read_force_recording(tmp_path / "rig", pressure_unit="kPa")
    assert len(data.force_n) == 59 - 20
    assert ("20 pressure sample(s) fall in pauses of /wrench up to 1 s long (its messages come every 0.005 s): left "
            "out, as their force would be made up") in data.warnings  # said on stderr too
    np.testing.assert_allclose(data.force_n, 50 * data.pressure_mpa - 0.5, atol=1e-4)  # what is left is measured
    # the real rig's wrench pauses 7 ms at most: nothing left out
    assert len(read_force_recording(real("velasale_suction_vert_trial_0.bag"), pressure_unit="hPa",
                                    absolute=True).force_n) == 304
    force_ns = np.array([0, 10, 20, 200, 210]) * 1_000_000
    bridged, _ = force_gaps(np.array([5, 100, 205]) * 1_000_000, force_ns, np.ones(3, bool), "/f")
    assert bridged.tolist() == [False, True, False]


@pytest.mark.parametrize("pull_sign", [1.0, -1.0])  # -1: a wrench sensor whose z points away from the pull
def test_fluid_pressure_is_absolute_by_its_definition(tmp_path, pull_sign):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    # a pump drawing the line from the atmosphere down to 42 kPa absolute; F = 50 N/MPa vacuum - 0.5 N
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    with Writer(tmp_path / "rig", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cp = w.add_connection("/cup/pressure", "sensor_msgs/msg/FluidPressure", typestore=ts)
        cf = w.add_connection("/ft/wrench", "geometry_msgs/msg/WrenchStamped", typestore=ts)
        for k in range(60):
            t = 10**9 + k * 50_000_000
            pa = 101_325.0 - k * 1000.0
            vac = (101_325.0 - pa) / 1e6
            hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=k), frame_id="")
            w.write(cp, t, ts.serialize_cdr(T["sensor_msgs/msg/FluidPressure"](header=hdr, fluid_pressure=pa,
                                                                               variance=0.0), cp.msgtype))
            v3 = T["geometry_msgs/msg/Vector3"]
            wrench = T["geometry_msgs/msg/Wrench"](force=v3(x=0.0, y=0.0, z=pull_sign * max(0.0, 50 * vac - 0.5)),
                                                   torque=v3(x=0.0, y=0.0, z=0.0))
            w.write(cf, t, ts.serialize_cdr(T["geometry_msgs/msg/WrenchStamped"](header=hdr, wrench=wrench),
                                            cf.msgtype))
    r = CliRunner().invoke(cli, ["fit-force", str(tmp_path / "rig"), "-o", str(tmp_path / "o")])
    assert r.exit_code == 0 and not r.stderr, r.output + r.stderr
    doc = json.loads((tmp_path / "o" / "force_fit.json").read_text())
    g = doc["groups"][0]
    assert g["slope_n_per_mpa"] == pytest.approx(50, rel=1e-6) and g["intercept_n"] == pytest.approx(-0.5, abs=1e-6)
    assert any("force taken as -F" in n for n in doc["notes"]) == (pull_sign < 0)
    # told they are gauge readings, the same samples fall with the "vacuum" and are flagged
    r = CliRunner().invoke(cli, ["fit-force", str(tmp_path / "rig"), "-o", str(tmp_path / "g"), "--gauge"])
    assert r.exit_code == 0 and "Warning: group all: the force falls as the vacuum rises" in r.stderr


def test_units_from_column_names(tmp_path):
    csv = tmp_path / "f.csv"
    csv.write_text("pressure_kpa,force_n\n10,0.5\n20,1.5\n30,2.5\n")
    d = read_force_table(csv)
    assert d.pressure_mpa.tolist() == pytest.approx([0.01, 0.02, 0.03])
    d = read_force_table(csv, pressure_unit="psi")   # the flag overrides the name
    assert d.pressure_mpa.tolist() == pytest.approx([0.0689476, 0.1378951, 0.2068427])
    # read as bar they would be 1-3 MPa: no suction rig's
    with pytest.raises(ForceError, match="reaches 3 MPa with the readings taken as bar"):
        read_force_table(csv, pressure_unit="bar")
    assert isinstance(d, ForceData)
    # vacuum gauges in mercury: 300 mmHg and 11.81 inHg are both 40 kPa
    for name, value in (("vacuum_mmhg", 300.0), ("vacuum (inHg)", 11.8118), ("vacuum_torr", 300.0)):
        csv.write_text(f'"{name}",force_n\n{value},1.5\n{2 * value},3.5\n')
        assert read_force_table(csv).pressure_mpa.tolist() == pytest.approx([0.04, 0.08], rel=1e-4), name
    csv.write_text("vacuum,force_n\n5.9059,0.5\n11.8118,1.5\n23.6236,3.5\n")
    r = CliRunner().invoke(cli, ["fit-force", str(csv), "-o", str(tmp_path / "o"), "--pressure-unit", "inHg"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "o" / "force_fit.json").read_text())["pressure_unit_in"] == "inHg"


def test_list_flags_take_several_values(tmp_path):
    r = CliRunner().invoke(cli, ["design-cup", "--vacuum-mpa", "0.04", "0.06", "--curvature-mm", "20", "22", "24",
                                 "-o", str(tmp_path)])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "cup_design.json").read_text())
    assert [round(p["diameter_mm"], 2) for p in doc["ports"]] == [9.99, 8.16]
    assert doc["settings"]["curvatures_mm"] == [20.0, 22.0, 24.0]
    assert doc["recommended"]["curvature_radius_mm"] == 24.0
    assert CliRunner().invoke(cli, ["design-cup", "--curvature-mm", "x", "-o", str(tmp_path)]).exit_code == 2


def test_a_lip_must_be_able_to_end_in_its_rim(tmp_path):
    # the rim is a circle on the lip's sphere, so D_s / 2 <= R_vs; a hemisphere (equality) is a cup
    from apple_cli.cup import lip_problem

    assert lip_problem(15.0, 30.0) is None and lip_problem(25.0, 30.0) is None
    assert "at least D_s / 2 (15 mm)" in lip_problem(14.9, 30.0)
    with pytest.raises(CupError, match="lip of curvature radius 10 mm cannot end in a 30 mm rim"):
        design_cup(curvatures_mm=(10.0, 25.0))
    # apples smaller than half the rim: any lip flatter than them is too curved for the rim
    with pytest.raises(CupError, match="R_vs under 14.5 mm.*at least 15 mm"):
        design_cup(min_radius_mm=14.5)
    assert design_cup(min_radius_mm=14.5, rim_diameter_mm=20.0).recommended["curvature_radius_mm"] == 14.0
    r = CliRunner().invoke(cli, ["design-cup", "--curvature-mm", "12", "25", "-o", str(tmp_path / "c")])
    assert r.exit_code == 2 and "--curvature-mm, --rim-diameter-mm: a lip of curvature radius 12 mm" in r.output
    assert not (tmp_path / "c").exists()


def test_a_vacuum_cannot_exceed_the_atmosphere(tmp_path):
    # vacuum = ambient - absolute >= 0, so a perfect vacuum draws 0.101325 MPa; 0.5 MPa is a
    # pump's supply pressure, and a port sized for it has 0.04 / 0.5 of the area 0.04 MPa needs
    from apple_cli.cup import vacuum_problem

    assert vacuum_problem(0.101325) is None and vacuum_problem((0.04, 0.06)) is None
    said = ("a vacuum of 0.5 MPa is more than the atmosphere's 0.101325 MPa, which a perfect vacuum would draw: "
            "give the vacuum under the cup (0.04-0.06 MPa in the paper), not a pump's supply pressure")
    assert vacuum_problem((0.04, 0.5, 0.2)) == said
    for call in (lambda: design_cup(vacuum_mpa=(0.04, 0.5)), lambda: port_diameter_mm(300.0, 0.5)):
        with pytest.raises(CupError) as err:
            call()
        assert str(err.value) == said
    assert port_diameter_mm(319.9, 0.1) == pytest.approx(2 * math.sqrt(319.9 / 1000 * 9.80665 / 0.1 / math.pi))
    r = CliRunner().invoke(cli, ["design-cup", "--vacuum-mpa", "0.04", "0.5", "-o", str(tmp_path / "c")])
    assert r.exit_code == 2 and r.output.splitlines()[-1] == f"Error: --vacuum-mpa: {said}"
    assert not (tmp_path / "c").exists()


def test_a_density_in_another_unit_is_refused(tmp_path):
    # 800 (an apple in kg/m^3) sized a 328 mm port for the caliper apples and was refused as a port
    # wider than the rim; 0.0008 (g/mm^3) sized a 1 mm one without a word
    from apple_cli.cup import density_problem, weight_from_diameter

    assert density_problem(0.8) is None and density_problem(1.1) is None
    for value, unit in ((800, "kg/m^3"), (0.0008, "g/mm^3")):
        said = (f"a density of {value:g} g/cm^3 is no fruit's (0.3 to 1.5; an apple's is about 0.8): in {unit} it "
                "would be 0.8 g/cm^3")
        assert density_problem(value) == said
        with pytest.raises(CupError) as err:
            read_measurements(real("ecopom_caliper_diameters.csv"), density_g_cm3=value)
        assert str(err.value) == said
        r = CliRunner().invoke(cli, ["design-cup", str(real("ecopom_caliper_diameters.csv")), "-o",
                                     str(tmp_path / "c"), "--density-g-cm3", str(value)])
        assert r.exit_code == 2 and r.output.splitlines()[-1] == f"Error: --density-g-cm3: {said}"
        assert not (tmp_path / "c").exists()
    assert density_problem(5.0).endswith("about 0.8)")  # no unit makes it a fruit's
    # an 80 mm apple at 0.8 g/cm^3: 214.5 g
    assert weight_from_diameter(80.0) == pytest.approx(0.8 * 4 / 3 * math.pi * 4.0 ** 3)


def test_sizing_flags_in_another_unit_are_refused(tmp_path):
    # --max-weight-g 0.32 (kg) sized a 0.32 mm port and --mass-g 0.3 a hold at no vacuum, without a word
    cases = (("design-cup", "--max-weight-g", "0.32", "0.32 g is no apple's (5-2000 g): in kg it would be 320 g, in lb 145.1 g"),
             ("design-cup", "--min-radius-mm", "3.5", "3.5 mm is no apple's (10-100 mm): in cm it would be 35 mm, in inches 88.9 mm"),
             ("fit-force", "--mass-g", "0.3", "0.3 g is no apple's (5-2000 g): in kg it would be 300 g, in lb 136.1 g"))
    for command, flag, value, said in cases:
        data = [str(PULL_TEST)] if command == "fit-force" else []
        r = CliRunner().invoke(cli, [command, *data, "-o", str(tmp_path / "o"), flag, value])
        assert r.exit_code == 2 and r.output.splitlines()[-1] == f"Error: {flag}: {said}", r.output
        assert not (tmp_path / "o").exists()
    with pytest.raises(CupError, match=r"^--max-weight-g: 0\.32 g is no apple's"):
        design_cup(max_weight_g=0.32)
    with pytest.raises(CupError, match=r"^--min-radius-mm: 265 mm is no apple's \(10-100 mm\); is it in another"):
        design_cup(min_radius_mm=265)
    with pytest.raises(ForceError, match=r"^mass: 0\.3 g is no apple's"):
        fit_force(read_force_table(PULL_TEST), mass_g=0.3)


def test_apples_cut_off_by_the_image_edge_are_measured_and_counted(tmp_path):
    """An apple half out of view reads small; design-cup still measures it (it may be the
    smallest, which the lip must seal on) and says how many were cut off."""
    from dataclasses import replace

    from apple_cli.clouds import apple_size
    from apple_cli.cup import measurements_from_detect
    from apple_cli.ply import read_ply
    from apple_cli.recordings.realsense_bag import write_realsense_bag
    from apple_cli.synth.scene import (COLOR_INTRINSICS, DEPTH_INTRINSICS, DEPTH_TO_COLOR, make_scene, noisy_depth,
                                       render_scene)

    spec = make_scene(11, 3, 4)
    small = spec.apples[0]  # R about 29 mm, the others 37-40
    edge_x = -COLOR_INTRINSICS.cx / COLOR_INTRINSICS.fx * small.centre[2]  # the image's left edge at its depth
    for name, x in (("inside", small.centre[0]), ("cut", edge_x - 0.1 * small.shape.a)):
        scene = render_scene(replace(spec, apples=[replace(small, centre=small.centre * [0, 1, 1] + [x, 0, 0])]
                                     + spec.apples[1:]), truth=False)
        write_realsense_bag(tmp_path / f"{name}.bag", [(1000, scene.color, noisy_depth(scene, 0))], COLOR_INTRINSICS,
                            DEPTH_INTRINSICS, DEPTH_TO_COLOR)
        r = CliRunner().invoke(cli, ["detect", str(tmp_path / f"{name}.bag"), "-o", str(tmp_path / name),
                                     "--detector", "color"])
        assert r.exit_code == 0, r.output
    inside, cut = (measurements_from_detect(tmp_path / name) for name in ("inside", "cut"))
    assert inside.count == cut.count == 4 and not any("cut off" in n for n in inside.notes)
    assert any(n.startswith("1 of them cut off by the image's edge") for n in cut.notes)
    assert cut.radius_mm.min() < inside.radius_mm.min() - 1.0  # half out of view, it reads small
    rows = (tmp_path / "cut" / "detections.csv").read_text().splitlines()[1:]
    at_edge = [row for row in rows if row.split(",")[3] == "0.0"]  # x1 at the border
    assert len(at_edge) == 1
    assert apple_size(read_ply(tmp_path / "cut" / at_edge[0].split(",")[9]).points)[1] < small.shape.a * 1000 - 1.0


@pytest.mark.parametrize("table,flags,said", [
    ("weight_g\n200\n", [], "{table}: no apple radius or diameter to choose the curvature from (give --min-radius-mm)"),
    ("diameter_mm\n80\n", ["--density-g-cm3", "0.8"], None),  # weights estimated from the size: sized
    ("weight_g,diameter_mm\n,\n,\n", [], "{table}: no apple with a usable weight, diameter or radius"),
    ("weight_g,diameter_mm\n200,80\n", ["--vacuum-mpa", "0.001"],
     "the port needs 50 mm, not less than the 30 mm rim: raise the vacuum or the rim diameter"),
])
def test_apple_sizes_that_cannot_size_a_cup_are_named(tmp_path, table, flags, said):
    # the refusals name the table they come from (the two "no apple ..." ones did not), and the
    # port that would not fit inside its rim says what to change; nothing is written
    path = tmp_path / "sizes.csv"
    path.write_text(table)
    res = CliRunner().invoke(cli, ["design-cup", str(path), "-o", str(tmp_path / "out"), *flags])
    if said is None:  # a sphere of 40 mm radius at 0.8 g/cm^3: 0.8 x 4/3 pi 4^3 = 214.47 g
        apples = json.loads((tmp_path / "out" / "cup_design.json").read_text())["apples"]
        assert res.exit_code == 0 and apples["weights_estimated"] == 1
        assert apples["sizing_weight_g"] == pytest.approx(0.8 * 4 / 3 * math.pi * 4.0 ** 3, rel=1e-12)
        return
    assert res.exit_code == 1 and res.output.strip() == f"Error: {said.format(table=path)}", res.output
    assert not (tmp_path / "out").exists()
