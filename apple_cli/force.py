"""Suction force against vacuum (paper section 3.3): read pull-test tables or recordings, fit
F = max(0, a p + b) per group, compare groups.

Pressure inside this module is vacuum in MPa (ambient minus absolute), force in newtons.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from apple_cli.errors import AppleSuctionError, require_number
from apple_cli.tables import numeric_columns, read_csv_table

# vacuum gauges also read in millimetres or inches of mercury (760 mmHg, 29.92 inHg: the atmosphere)
TO_MPA = {"pa": 1e-6, "hpa": 1e-4, "kpa": 1e-3, "mpa": 1.0, "bar": 0.1, "psi": 0.00689475729,
          "mmhg": 133.322387415e-6, "torr": 101325.0 / 760.0 * 1e-6, "inhg": 3386.389e-6}
UNIT_NAMES = {"pa": "Pa", "hpa": "hPa", "kpa": "kPa", "mpa": "MPa", "bar": "bar", "psi": "psi", "mmhg": "mmHg",
              "torr": "Torr", "inhg": "inHg"}
FORCE_TO_N = {"n": 1.0, "kn": 1e3, "mn": 1e-3, "kgf": 9.80665, "gf": 9.80665e-3, "lbf": 4.4482216152605}
FORCE_UNIT_NAMES = {"n": "N", "kn": "kN", "mn": "mN", "kgf": "kgf", "gf": "gf", "lbf": "lbf"}
# what a force column's name may end in, per unit; a load cell or force gauge set to "kg" or
# "g" shows kilograms- or grams-force
_FORCE_SUFFIXES = {"n": "n", "newton": "n", "newtons": "n", "kn": "kn", "mn": "mn", "kgf": "kgf", "kg": "kgf",
                   "gf": "gf", "g": "gf", "lbf": "lbf", "lb": "lbf"}
PRESSURE_TYPES = {"std_msgs/msg/Float32", "std_msgs/msg/Float64", "sensor_msgs/msg/FluidPressure"}
FORCE_TYPES = {"geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench", "std_msgs/msg/Float32",
               "std_msgs/msg/Float64"}


class ForceError(AppleSuctionError):
    """Force data that cannot be read or fitted."""


@dataclass
class ForceData:
    """Aligned pull-test samples.

    Attributes:
        pressure_mpa: (N,) vacuum, MPa (below ambient, whatever the input's unit).
        force_n: (N,) force, newtons.
        group: (N,) str labels of the tests (cup, trial); ``"all"`` without grouping.
        source: the file read.
        pressure_unit: the unit the vacuum was read in.
        notes: what the reader chose or found (units, columns, topics, samples left out).
        absolute: the readings were absolute pressures (vacuum = ambient - p).
        force_unit: the unit the force was read in.
        warnings: notes the CLI also says on stderr.
        pull_axis: the wrench axis that carries the pull, where ``--force-axis`` is not it.
    """

    pressure_mpa: np.ndarray
    force_n: np.ndarray
    group: np.ndarray
    source: str
    pressure_unit: str
    notes: list[str]
    absolute: bool = False
    force_unit: str = "N"
    warnings: list[str] = field(default_factory=list)
    pull_axis: str | None = None


def _unit_of(name: str) -> str | None:
    m = re.search(r"[_\s(\[](pa|hpa|kpa|mpa|bar|psi|mmhg|torr|inhg)[)\]]?$", name.strip().lower())
    return m.group(1) if m else None


def force_unit_key(unit: str) -> str:
    """The key of ``FORCE_TO_N`` for a force unit (any case; ``kg``, ``g`` and ``lb`` are taken
    as kilograms-, grams- and pounds-force).

    Args:
        unit: the unit as written (``kN``, ``lbf``...).

    Returns:
        The key (``n``, ``kn``, ``kgf``...).

    Raises:
        ForceError: a unit this does not know.
    """
    key = _FORCE_SUFFIXES.get(unit.strip().lower())
    if key is None:
        raise ForceError(f"unknown force unit {unit!r} (use N, kN, mN, kgf, gf or lbf)")
    return key


def _force_unit_of(name: str) -> str | None:
    """The unit a force column's name ends in (``force_kgf``, ``Force (N)``, ``force N``): a
    key of ``FORCE_TO_N``; "" for a suffix that is no unit (``force_z``, ``force (raw)``); None
    without one (``force``, ``force reading``: a last word is a unit only when it names one)."""
    name = name.strip().lower()
    m = re.search(r"(?:_([a-z]+)|[(\[]([a-z]+)[)\]])$", name)
    if m:
        return _FORCE_SUFFIXES.get(m.group(1) or m.group(2), "")
    m = re.search(r"\s([a-z]+)$", name)
    return _FORCE_SUFFIXES.get(m.group(1)) if m else None


# beyond these only a wrong unit (kPa read as MPa, say) gives a reading: an absolute sensor on
# the vacuum line reads at most about the atmosphere, 0.101 MPa; a gauge reading (vacuum, or a
# pump's supply pressure such as the paper's 0.1-0.5 MPa) stays well below 20 bar
MAX_ABSOLUTE_MPA = 0.2
MAX_GAUGE_MPA = 2.0
NEGATIVE_NOISE_MPA = 1e-3  # readings this far under 0 are noise about a sensor's zero, not a sign convention
NEGATIVE_NOISE_N = 0.05  # likewise for a force sensor's zero
# the atmosphere on the ground: about 34 kPa on Everest's summit, 107 kPa at the Dead Sea
AMBIENT_KPA_RANGE = (30.0, 110.0)


def ambient_problem(ambient_kpa: float) -> str | None:
    """Why an ambient pressure (kPa) is no atmosphere's on the ground, or None.

    A rig's ambient pressure lies within :data:`AMBIENT_KPA_RANGE`; a value outside it is in
    another unit (1013.25 is the atmosphere in hPa, 14.7 in psi), and would shift every
    vacuum by the difference.

    Args:
        ambient_kpa: the value given.

    Returns:
        A message for the user that names the unit the value looks like, or None.
    """
    lo, hi = AMBIENT_KPA_RANGE
    if lo <= ambient_kpa <= hi:
        return None
    problem = (f"an ambient pressure of {ambient_kpa:g} kPa is no atmosphere's on the ground ({lo:g} to {hi:g} kPa, "
               "101.325 at sea level)")
    # of the units that make it an atmosphere, the one nearest the standard (760 is Torr, not hPa)
    looks = sorted((abs(ambient_kpa * mpa * 1e3 - 101.325), key) for key, mpa in TO_MPA.items()
                   if key != "kpa" and lo <= ambient_kpa * mpa * 1e3 <= hi)
    if looks:
        key = looks[0][1]
        return f"{problem}: in {UNIT_NAMES[key]} it would be {ambient_kpa * TO_MPA[key] * 1e3:.4g} kPa"
    return problem


def _shown_positive(values: np.ndarray, noise: float, notes: list[str] | None, said: str) -> np.ndarray:
    """``values``, negated where a sensor shows its quantity as negative (its sign convention),
    and then ``said`` in ``notes``: some readings lie below ``-noise``, and their positive part
    is at most a tenth of their negative one (noise about the sensor's zero)."""
    lo, hi = (float(values.min()), float(values.max())) if len(values) else (0.0, 0.0)
    if not (lo < -noise and hi <= -0.1 * lo):
        return values
    if notes is not None:
        notes.append(said)
    return -values


def to_vacuum_mpa(values, unit: str, absolute: bool = False, ambient_kpa: float = 101.325,
                  source: str = "pressure", notes: list[str] | None = None) -> np.ndarray:
    """Convert pressure readings to vacuum in MPa.

    Gauge readings below the atmosphere, as vacuum sensors show them (-60 kPa), are vacuum
    -p: readings whose positive part is at most a tenth of their negative one (noise about
    zero) are taken so, and said in ``notes``.

    Args:
        values: readings in ``unit``.
        unit: Pa, hPa, kPa, MPa, bar, psi, mmHg, Torr or inHg (any case).
        absolute: the readings are absolute pressures; vacuum = ambient - p.
        ambient_kpa: ambient pressure for ``absolute``.
        source: where the readings come from, for messages.
        notes: where to say how the readings were taken (None: not said).

    Returns:
        The vacuum (MPa), an array shaped as ``values``.

    Raises:
        ForceError: an unknown unit, an ambient pressure that is not a positive finite number
            or not an atmosphere's (``absolute``; :func:`ambient_problem`), readings beyond
            ``MAX_ABSOLUTE_MPA`` (absolute) or ``MAX_GAUGE_MPA`` (gauge), which only a wrong
            unit gives, or absolute readings below 0 (gauge readings).
    """
    key = unit.lower()
    if absolute:
        ambient_kpa = require_number(ambient_kpa, "ambient pressure (kPa)", ForceError, 0.0, above=True)
        problem = ambient_problem(ambient_kpa)
        if problem:
            raise ForceError(problem)
    if key not in TO_MPA:
        raise ForceError(f"unknown pressure unit {unit!r} (use {', '.join(UNIT_NAMES.values())})")
    p = np.asarray(values, float) * TO_MPA[key]
    limit = MAX_ABSOLUTE_MPA if absolute else MAX_GAUGE_MPA
    worst = float(np.max(np.abs(p))) if len(p) else 0.0
    if worst > limit:
        raise ForceError(f"{source}: the {'absolute pressure' if absolute else 'pressure'} reaches {worst:.4g} MPa "
                         f"with the readings taken as {UNIT_NAMES.get(key, unit)}, more than {limit:g} MPa: they "
                         f"are in another unit (give --pressure-unit, or a suffix such as _kpa on the column)")
    lo = float(p.min()) if len(p) else 0.0
    if absolute:
        if lo < -NEGATIVE_NOISE_MPA:
            raise ForceError(f"{source}: absolute pressures go down to {lo * 1e3:.4g} kPa, below a perfect vacuum: "
                             "they are gauge readings (leave out --absolute)")
        return ambient_kpa * 1e-3 - p
    return _shown_positive(p, NEGATIVE_NOISE_MPA, notes, f"the gauge readings lie below the atmosphere (down to "
                           f"{lo * 1e3:.4g} kPa), as a vacuum sensor shows them: vacuum taken as -p")


def to_pull_force_n(values_n, source: str = "force", notes: list[str] | None = None) -> np.ndarray:
    """Force readings (N) as the pull on the cup, positive.

    A load cell or wrench sensor may show tension as negative (its axis points away from the
    pull): readings whose positive part is at most a tenth of their negative one (noise about
    zero) are taken as -F, and said in ``notes``. Read as they are, they fitted a falling line,
    whose note blamed the pressure; "fixed" with ``--absolute``, that gave a rising line with a
    wrong intercept and no word.

    Args:
        values_n: the readings, N.
        source: where the readings come from, for the note.
        notes: where to say how the readings were taken (None: not said).

    Returns:
        The pull force, N.
    """
    f = np.asarray(values_n, float)
    lo = float(f.min()) if len(f) else 0.0
    return _shown_positive(f, NEGATIVE_NOISE_N, notes, f"the {source} readings are negative (down to {lo:.4g} N), as "
                           "a sensor that shows tension so reads a pull: force taken as -F")


def read_force_table(path: str | Path, pressure_col: str | None = None, force_col: str | None = None,
                     group_by=(), pressure_unit: str | None = None, absolute: bool | None = False,
                     ambient_kpa: float = 101.325, force_unit: str | None = None) -> ForceData:
    """Read a pull-test CSV.

    By default the pressure is the first column whose name starts with ``pressure`` (else
    ``vacuum``) and the force the first starting with ``force``; the pressure unit comes from a
    name suffix (``_mpa``, ``_kpa``, ``_hpa``, ``_pa``, ``_bar``, ``_psi``, ``_mmhg``, ``_torr``,
    ``_inhg``), else MPa, and the force unit likewise (``_n``, ``_kn``, ``_mn``, ``_kgf`` or
    ``_kg``, ``_gf`` or ``_g``, ``_lbf`` or ``_lb``), else N.

    Args:
        path: the CSV file.
        pressure_col, force_col: column names to use instead.
        group_by: columns whose value combinations form the groups.
        pressure_unit: overrides the unit from the name.
        absolute, ambient_kpa: see :func:`to_vacuum_mpa` (None: gauge readings).
        force_unit: overrides the force unit from the name (see :func:`force_unit_key`).

    Returns:
        The samples; rows with an empty pressure or force are dropped (counted in ``notes``).

    Raises:
        ForceError: unreadable CSV, missing columns, text in number columns, a force column
            found by its name whose suffix is no force unit, no rows, readings only a wrong
            pressure unit gives.
    """
    path = Path(path)
    group_by = tuple(dict.fromkeys(group_by))  # a column named twice groups once
    df = read_csv_table(path, ForceError, "a CSV file or a recording", text_columns=group_by,
                        instead="not a pull test")
    names = [str(c) for c in df.columns]

    def pick(given, prefixes, what):
        if given is not None:
            if given not in names:
                raise ForceError(f"{path}: no column {given!r} (columns: {', '.join(names)})")
            return given
        for prefix in prefixes:
            for c in names:
                if c.strip().lower().startswith(prefix):
                    return c
        raise ForceError(f"{path}: no {what} column (a name starting with {' or '.join(prefixes)}; "
                         f"columns: {', '.join(names)})")

    pcol = pick(pressure_col, ("pressure", "vacuum"), "pressure")
    fcol = pick(force_col, ("force",), "force")
    for g in group_by:
        if g not in names:
            raise ForceError(f"{path}: no grouping column {g!r} (columns: {', '.join(names)})")
    notes = []
    named_force, named_pressure = _force_unit_of(fcol), _unit_of(pcol)  # the units the names give
    if force_unit is not None:
        funit = force_unit_key(force_unit)
    else:
        funit = named_force
        if funit == "" and force_col is None:
            raise ForceError(f"{path}: force column {fcol!r} names no force unit (N, kN, mN, kgf, gf or lbf: a "
                             "suffix such as _n, or --force-unit)")
        if not funit:
            funit = "n"
            notes.append(f"force unit of {fcol!r} assumed N (its name gives none; use --force-unit)")
    unit = pressure_unit or named_pressure
    # a flag that says another unit than the column's name: the flag wins, and is said
    warnings = []
    if force_unit is not None and named_force and named_force != funit:
        warnings.append(f"--force-unit {FORCE_UNIT_NAMES[funit]} read {fcol!r} in {FORCE_UNIT_NAMES[funit]}, not "
                        f"the {FORCE_UNIT_NAMES[named_force]} its name gives")
    if pressure_unit is not None and named_pressure not in (None, pressure_unit.lower()):
        given = UNIT_NAMES.get(pressure_unit.lower(), pressure_unit)
        warnings.append(f"--pressure-unit {given} read {pcol!r} in {given}, not the {UNIT_NAMES[named_pressure]} "
                        f"its name gives")
    if unit is None:
        unit = "mpa"
        notes.append(f"pressure unit of {pcol!r} assumed MPa (no unit suffix; use --pressure-unit)")
    if pcol == fcol:
        raise ForceError(f"{path}: {pcol!r} cannot be both the pressure and the force column")
    nums = numeric_columns(df[[pcol, fcol]], path, ForceError)
    values = {c: nums[c].to_numpy(float) for c in (pcol, fcol)}
    keep = np.isfinite(values[pcol]) & np.isfinite(values[fcol])
    if not keep.any():
        raise ForceError(f"{path}: no row with both {pcol!r} and {fcol!r}")
    if (~keep).any():
        notes.append(f"{int((~keep).sum())} row(s) with an empty pressure or force skipped")
    if group_by:
        cells = df[list(group_by)]
        empty = int((cells.isna().any(axis=1) & keep).sum())
        if empty:
            notes.append(f"{empty} row(s) without a {' or '.join(map(repr, group_by))} value, grouped as (empty)")
        labels = cells.fillna("(empty)").agg(lambda r: ", ".join(f"{k}={v}" for k, v in r.items()), axis=1)
        group = labels.to_numpy(str)[keep]
    else:
        group = np.full(int(keep.sum()), "all")
    vacuum = to_vacuum_mpa(values[pcol][keep], unit, bool(absolute), ambient_kpa, source=str(path), notes=notes)
    if funit != "n":
        notes.append(f"force read in {FORCE_UNIT_NAMES[funit]} (x {FORCE_TO_N[funit]:g} N)")
    force = to_pull_force_n(values[fcol][keep] * FORCE_TO_N[funit], repr(fcol), notes)
    return ForceData(vacuum, force, group, str(path),
                     UNIT_NAMES.get(unit.lower(), unit), notes, bool(absolute), FORCE_UNIT_NAMES[funit], warnings)


def read_force_recording(path: str | Path, pressure_topic: str | None = None, force_topic: str | None = None,
                         pressure_unit: str | None = None, absolute: bool | None = None,
                         ambient_kpa: float = 101.325, force_axis: str = "z",
                         force_unit: str | None = None) -> ForceData:
    """Read a pull test from a ROS1 bag, rosbag2 folder or MCAP.

    Pressure: std_msgs Float32/Float64 (unit required via ``pressure_unit``) or
    sensor_msgs/FluidPressure (Pa, and absolute unless ``absolute`` is False: the message
    defines it so; a Float is gauge vacuum unless ``absolute``). Force: geometry_msgs
    WrenchStamped/Wrench (``force_axis`` x, y, z or norm) or Float32/Float64, in N unless
    ``force_unit`` (:func:`force_unit_key`) says otherwise. Topics are
    found by type and name when not given. The force is interpolated linearly at each pressure
    sample's time (receive time in the recording), inside the time span both cover.

    Args:
        path: a ``.bag``, ``.mcap`` or rosbag2 folder.
        pressure_topic, force_topic: the topics to read (found by type and name when None).
        pressure_unit: the pressure's unit (``Pa``, ``hPa``, ``kPa``, ``MPa``, ``bar``, ``psi``,
            ...): required for a Float; a FluidPressure is Pa, as its message defines, unless a
            unit is given (a driver that publishes hPa in it).
        absolute: the pressures are absolute (vacuum = ambient - p) or gauge vacuum (False);
            None: the message type decides, as above.
        ambient_kpa: the atmosphere that absolute readings are taken from.
        force_axis: the wrench axis that carries the pull (``x``, ``y``, ``z``) or ``norm``.
        force_unit: the force's unit (:func:`force_unit_key`; None: N).

    Returns:
        :class:`ForceData`, one sample per pressure reading that a force spans, group ``all``.

    Raises:
        ForceError: unreadable recording, a missing topic (the message lists those present),
            no overlap in time, a Float pressure without a unit, readings only a wrong unit gives.
    """
    from apple_cli.recordings.base import RecordingError, damage_message, open_any_reader

    from apple_cli.inputkind import recording_suffix_problem

    path = Path(path)
    funit = force_unit_key(force_unit) if force_unit is not None else "n"
    # rosbags would say: Unrecognized storage format
    if (problem := recording_suffix_problem(path, "not a pull test", "neither a pull-test table (.csv, .tsv, .txt) "
                                            "nor a recording (.bag, .mcap or a rosbag2 folder)")) is not None:
        raise ForceError(f"{path}: {problem}")
    try:
        reader = open_any_reader(path)
    except RecordingError as exc:
        raise ForceError(str(exc)) from exc
    try:
        conns = {c.topic: c.msgtype for c in reader.connections}
        present = ", ".join(f"{t} ({m})" for t, m in sorted(conns.items())) or "none"
        ptopic, ftopic = pull_test_topics(conns, pressure_topic, force_topic)
        for kind, given, topic in (("pressure", pressure_topic, ptopic), ("force", force_topic, ftopic)):
            if topic is None:
                from apple_cli.export import EXPORT_KIND, written_by_export

                if written_by_export(conns):
                    raise ForceError(f"{path}: {EXPORT_KIND}, not a pull test: info lists its topics")
                types = ", ".join(sorted(PRESSURE_TYPES if kind == "pressure" else FORCE_TYPES))
                what = f"topic {given} not found" if given else f"no {kind} topic ({types})"
                raise ForceError(f"{path}: {what}; topics present: {present}")
        ptype, ftype = conns[ptopic], conns[ftopic]
        unit = pressure_unit or ("Pa" if ptype.endswith("FluidPressure") else None)
        if absolute is None:
            absolute = ptype.endswith("FluidPressure")
        pt, pv, ft, fv, fxyz = [], [], [], [], []
        wanted = [c for c in reader.connections if c.topic in (ptopic, ftopic)]
        try:
            for conn, stamp, raw in reader.messages(connections=wanted):
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.topic == ptopic:
                    pt.append(stamp)
                    pv.append(float(msg.fluid_pressure if ptype.endswith("FluidPressure") else msg.data))
                else:
                    ft.append(stamp)
                    fv.append(_force_value(msg, ftype, force_axis))
                    if (xyz := _force_vector(msg, ftype)) is not None:
                        fxyz.append(xyz)
        except ForceError:
            raise
        except Exception as exc:
            raise ForceError(f"{path}: damaged recording ({damage_message(exc)})") from exc
    finally:
        reader.close()
    if unit is None:
        raise ForceError(f"{path}: {ptopic} ({ptype}) carries no unit: give --pressure-unit{_unit_hint(pv)}")
    if len(pt) < 2 or len(ft) < 2:
        raise ForceError(f"{path}: too few messages ({len(pt)} on {ptopic}, {len(ft)} on {ftopic})")
    pt, pv, ft, fv = (np.asarray(x) for x in (pt, pv, ft, fv))
    order = np.argsort(ft, kind="stable")
    ft, fv = ft[order], fv[order]
    inside = (pt >= ft[0]) & (pt <= ft[-1]) & np.isfinite(pv)
    if inside.sum() < 2:
        raise ForceError(f"{path}: {ptopic} and {ftopic} do not overlap in time")
    bridged, gap_note = force_gaps(pt, ft, inside, ftopic)
    inside &= ~bridged
    if inside.sum() < 2:
        raise ForceError(f"{path}: {gap_note}, and fewer than 2 pressure samples are left")
    force = np.interp((pt[inside] - ft[0]).astype(float), (ft - ft[0]).astype(float), fv) * FORCE_TO_N[funit]
    in_unit = "" if funit == "n" else f", {FORCE_UNIT_NAMES[funit]}"
    notes = [f"{ptopic} ({ptype}, {UNIT_NAMES.get(unit.lower(), unit)}{', absolute' if absolute else ''}) and "
             f"{ftopic} ({ftype}{in_unit}, axis {force_axis}); force interpolated at {int(inside.sum())} pressure "
             "samples"]
    vacuum = to_vacuum_mpa(pv[inside], unit, absolute, ambient_kpa, source=str(path), notes=notes)
    force = to_pull_force_n(force, f"{ftopic} (axis {force_axis})", notes)
    wrench = np.asarray(fxyz, float).reshape(-1, 3) * FORCE_TO_N[funit]
    warnings = [w for w in (gap_note, pull_axis_note(wrench, force_axis)) if w]
    return ForceData(vacuum, force, np.full(int(inside.sum()), "all"), str(path), UNIT_NAMES.get(unit.lower(), unit),
                     notes, bool(absolute), FORCE_UNIT_NAMES[funit], warnings, pull_axis_of(wrench, force_axis))


MIN_FORCE_GAP_NS = 100_000_000  # a force topic's gaps shorter than this are bridged however fast it runs


def force_gaps(pressure_ns: np.ndarray, force_ns: np.ndarray, inside: np.ndarray, force_topic: str
               ) -> tuple[np.ndarray, str | None]:
    """The pressure samples that fall in a gap of the force topic, where interpolation would
    make their force up (a recorder that dropped messages, a sensor that stalled).

    A gap is a pause between two force messages of more than ten times the topic's median
    period, and at least ``MIN_FORCE_GAP_NS``: the real velasale rig's wrench comes every 2.1 ms,
    its longest pause 7 ms.

    Args:
        pressure_ns, force_ns: the messages' times (ns); ``force_ns`` sorted.
        inside: the pressure samples within the force topic's time span.
        force_topic: its name, for the note.

    Returns:
        ``(in a gap, note)``: a mask over the pressure samples, and a note that counts them and
        names the longest gap (None when there is none).
    """
    period = float(np.median(np.diff(force_ns)))
    limit = max(10.0 * period, MIN_FORCE_GAP_NS)
    after = np.clip(np.searchsorted(force_ns, pressure_ns, side="right"), 1, len(force_ns) - 1)
    pause = (force_ns[after] - force_ns[after - 1]).astype(float)
    bridged = inside & (pause > limit)
    if not bridged.any():
        return bridged, None
    return bridged, (f"{int(bridged.sum())} pressure sample(s) fall in pauses of {force_topic} up to "
                     f"{pause[bridged].max() / 1e9:.3g} s long (its messages come every {period / 1e9:.3g} s): left "
                     "out, as their force would be made up")


def pull_axis_of(forces: np.ndarray, axis: str) -> str | None:
    """The wrench axis that carries the pull, where ``axis`` is not it; None otherwise.

    A pull test loads one axis of the force sensor, and which one depends on how the sensor is
    mounted: the real velasale rig pulls along z, its x and y spanning a quarter of that or less.

    Args:
        forces: (N, 3) the wrench's force readings, N.
        axis: ``x``, ``y``, ``z`` or ``norm`` (the norm takes every axis: None).

    Returns:
        The axis whose readings span more than twice those of ``axis``, or None.
    """
    if axis not in "xyz" or len(forces) < 2:
        return None
    spans = np.ptp(forces, axis=0)
    widest = int(np.argmax(spans))
    return "xyz"[widest] if spans[widest] > 2.0 * spans["xyz".index(axis)] else None


def pull_axis_note(forces: np.ndarray, axis: str) -> str | None:
    """What to tell a user whose ``--force-axis`` is not the wrench's pull axis
    (:func:`pull_axis_of`); None otherwise. Fitted on a side axis, the line is mostly noise,
    with nothing to say why.

    Args:
        forces: (N, 3) the wrench's force readings, N.
        axis: ``x``, ``y``, ``z`` or ``norm``.

    Returns:
        The note, naming both axes' spans, or None.
    """
    other = pull_axis_of(forces, axis)
    if other is None:
        return None
    spans = np.ptp(forces, axis=0)
    return (f"the force was read on the wrench's {axis} axis, whose readings span {spans['xyz'.index(axis)]:.3g} N, "
            f"while its {other} axis spans {spans['xyz'.index(other)]:.3g} N: if {other} is the pull axis, give "
            f"--force-axis {other}")


def _unit_hint(readings) -> str:
    """What a unitless pressure's readings suggest: the atmosphere (about 1013 hPa) among
    them means an absolute sensor in hPa, as on the real velasale rig."""
    values = np.asarray(readings, float)
    values = values[np.isfinite(values)]
    if not len(values):
        return ""
    lo, hi = float(values.min()), float(values.max())
    hint = f" (its readings span {lo:.4g} to {hi:.4g}"
    if 0 < lo and 900 <= hi <= 1100:
        hint += "; an absolute sensor in hPa reads the atmosphere as about 1013: --pressure-unit hPa --absolute"
    return hint + ")"


def pull_test_topics(types: dict[str, str], pressure_topic: str | None = None, force_topic: str | None = None
                     ) -> tuple[str | None, str | None]:
    """The pressure and force topics :func:`read_force_recording` reads.

    Args:
        types: topic -> message type of a recording.
        pressure_topic, force_topic: topics named by the user (None: found by type and name).

    Returns:
        ``(pressure topic, force topic)``, each None where none is found.
    """
    ptopic = _find_topic(types, pressure_topic, PRESSURE_TYPES, ("pressure", "vacuum"))
    ftopic = _find_topic(types, force_topic, FORCE_TYPES - {"std_msgs/msg/Float32", "std_msgs/msg/Float64"}
                         if force_topic is None else FORCE_TYPES, ("wrench", "force", "ft"))
    return ptopic, ftopic


def _find_topic(conns, given, types, words):
    if given is not None:
        return given if given in conns else None
    for t, m in sorted(conns.items()):
        if m in types and any(w in t.lower() for w in words):
            return t
    typed = [t for t, m in sorted(conns.items()) if m in types and not m.startswith("std_msgs")]
    return typed[0] if typed else None


def _force_vector(msg, msgtype: str) -> tuple[float, float, float] | None:
    """A Wrench's force; None for a Float force topic."""
    if msgtype.startswith("std_msgs"):
        return None
    f = msg.wrench.force if msgtype.endswith("WrenchStamped") else msg.force
    return float(f.x), float(f.y), float(f.z)


def _force_value(msg, msgtype: str, axis: str) -> float:
    xyz = _force_vector(msg, msgtype)
    if xyz is None:
        return float(msg.data)
    return math.hypot(*xyz) if axis == "norm" else xyz["xyz".index(axis)]


# the readers' settings that only one kind of input has: a table's columns and groups, a
# recording's topics and wrench axis
TABLE_ONLY = ("pressure_col", "force_col", "group_by")
RECORDING_ONLY = ("pressure_topic", "force_topic", "force_axis")


def is_force_table(path: str | Path) -> bool:
    """Whether a file is read as a pull-test table, not a recording.

    Args:
        path: the input.

    Returns:
        True for the suffixes ``.csv``, ``.tsv`` and ``.txt`` (any case).
    """
    return Path(path).suffix.lower() in (".csv", ".tsv", ".txt")


def misplaced_force_settings(path: str | Path, **kwargs) -> list[str]:
    """The settings given (not None or empty) that only the other kind of input has: a table's
    ``group_by`` for a recording, a recording's ``force_axis`` for a table. Read as they were,
    they were dropped without a word.

    Args:
        path: the input.
        **kwargs: the settings, as :func:`read_force_data` takes them.

    Returns:
        Their names, in the order of :data:`TABLE_ONLY` or :data:`RECORDING_ONLY`; none for a
        spreadsheet, which is neither kind (:func:`read_force_data` says what it is).
    """
    from apple_cli.inputkind import SPREADSHEET_SUFFIXES

    if Path(path).suffix.lower() in SPREADSHEET_SUFFIXES:
        return []
    other = RECORDING_ONLY if is_force_table(path) else TABLE_ONLY
    return [k for k in other if kwargs.get(k) not in (None, (), [])]


def misplaced_problem(path: str | Path, names) -> str:
    """The message for :func:`misplaced_force_settings`' settings.

    Args:
        path: the input.
        names: the settings as the caller calls them (keyword arguments, or the CLI's flags).

    Returns:
        One line: which kind of input they are for, and which kind ``path`` is.
    """
    kind, other = ("a table", "a recording") if is_force_table(path) else ("a recording", "a CSV table")
    return f"{', '.join(names)}: for {other}, and {path} is {kind}"


def read_force_data(path: str | Path, **kwargs) -> ForceData:
    """Pull-test samples from a CSV table (by suffix ``.csv``/``.tsv``/``.txt``) or a recording.

    Args:
        path: the table or recording.
        **kwargs: the settings of :func:`read_force_table` (columns) or
            :func:`read_force_recording` (topics), and those both take (``pressure_unit``,
            ``absolute``, ``ambient_kpa``, ``force_unit``); None means unset.

    Returns:
        :class:`ForceData`: vacuum in MPa and force in N, one group per test.

    Raises:
        ForceError: as the reader; a spreadsheet (its sheet saved as CSV is read); a setting
            that only the other kind of input has (:func:`misplaced_force_settings`).
    """
    from apple_cli.inputkind import spreadsheet_note

    p = Path(path)
    if (note := spreadsheet_note(p)) is not None:  # neither a table by its suffix nor a recording
        raise ForceError(f"{p}: {note}")
    table = is_force_table(p)
    wrong = misplaced_force_settings(p, **kwargs)
    if wrong:
        raise ForceError(misplaced_problem(p, wrong))
    shared = ("pressure_unit", "absolute", "ambient_kpa", "force_unit")
    keys = TABLE_ONLY + shared if table else RECORDING_ONLY + shared
    reader = read_force_table if table else read_force_recording
    return reader(p, **{k: v for k, v in kwargs.items() if k in keys and v is not None})


@dataclass
class LineFit:
    """F = max(0, a p + b) fitted on the samples where a p + b > 0.

    Attributes:
        group: the test fitted.
        slope: a, N/MPa.
        intercept: b, N.
        r2, residual_sd: of the linear part (residual SD in N).
        n: samples in the linear part.
        n_total: samples of the group.
        slope_se, intercept_se, cov_ab: the fit's standard errors and covariance.
        sse: sum of squared residuals of the linear part (N^2).
    """

    group: str
    slope: float
    intercept: float
    r2: float
    residual_sd: float
    n: int
    n_total: int
    slope_se: float
    intercept_se: float
    cov_ab: float
    sse: float

    @property
    def threshold(self) -> float:
        """p0 = -b/a, the vacuum where the force starts."""
        return -self.intercept / self.slope if self.slope else math.nan

    def ci95(self) -> dict:
        """95 % intervals (t distribution) of slope and intercept; the threshold's by the delta method.

        Returns:
            ``{"slope_n_per_mpa", "intercept_n", "threshold_mpa"}``, each ``[low, high]`` (NaN
            with fewer than three samples in the linear part).
        """
        from scipy import stats

        dof = self.n - 2
        t = float(stats.t.ppf(0.975, dof)) if dof > 0 else math.nan
        a, b = self.slope, self.intercept
        var_p0 = (self.intercept_se ** 2 / a ** 2 + b ** 2 * self.slope_se ** 2 / a ** 4
                  - 2 * b * self.cov_ab / a ** 3) if a else math.nan
        se_p0 = math.sqrt(var_p0) if var_p0 >= 0 else math.nan
        p0 = self.threshold
        return {"slope_n_per_mpa": [a - t * self.slope_se, a + t * self.slope_se],
                "intercept_n": [b - t * self.intercept_se, b + t * self.intercept_se],
                "threshold_mpa": [p0 - t * se_p0, p0 + t * se_p0]}

    def predict(self, p) -> np.ndarray:
        """The fitted force, ``max(0, a p + b)``.

        Args:
            p: vacuum (MPa), a number or an array.

        Returns:
            The force (N), shaped as ``p``.
        """
        return np.maximum(0.0, self.slope * np.asarray(p, float) + self.intercept)

    def pressure_for(self, force_n: float) -> float:
        """Where the fitted force reaches a force.

        Args:
            force_n: the force (N).

        Returns:
            The vacuum (MPa); NaN where the line never rises to it (a slope of 0 or less).
        """
        return (force_n - self.intercept) / self.slope if self.slope > 0 else math.nan

    def as_dict(self) -> dict:
        """This group's entry in ``force_fit.json``."""
        return {"group": self.group, "slope_n_per_mpa": self.slope, "intercept_n": self.intercept, "r2": self.r2,
                "threshold_mpa": self.threshold, "n": self.n, "n_total": self.n_total,
                "residual_sd_n": self.residual_sd, "ci95": self.ci95()}


def _ols(p, f):
    X = np.column_stack([p, np.ones_like(p)])
    coef, *_ = np.linalg.lstsq(X, f, rcond=None)
    resid = f - X @ coef
    return coef, resid, X


def fit_hinge(pressure_mpa, force_n, group: str = "all") -> LineFit:
    """Least squares of F = max(0, a p + b).

    The hinge's least-squares condition is ordinary least squares over the samples the line
    predicts positive, so the active set is iterated to a fixed point from a fit on the samples
    with a positive force.

    Args:
        pressure_mpa: vacuum readings (MPa), any shape (flattened).
        force_n: the force (N) at each reading.
        group: the group's name, for the fit and the messages.

    Returns:
        :class:`LineFit`: slope (N/MPa), intercept (N), their standard errors and covariance,
        R^2 and residual SD over the linear part, and its sample count.

    Raises:
        ForceError: readings that are not finite numbers or not one force per pressure,
            fewer than 3 samples in the linear part, or no pressure spread.
    """
    try:
        p = np.asarray(pressure_mpa, float).ravel()
        f = np.asarray(force_n, float).ravel()
    except (TypeError, ValueError) as exc:
        raise ForceError(f"group {group}: readings must be numbers ({exc})") from None
    if len(p) != len(f):
        raise ForceError(f"group {group}: {len(p)} pressure(s) but {len(f)} force(s)")
    if not (np.isfinite(p).all() and np.isfinite(f).all()):
        raise ForceError(f"group {group}: readings must be finite (NaN or infinity among them)")
    if len(p) < 3:
        raise ForceError(f"group {group}: {len(p)} sample(s), at least 3 needed")
    active = f > 0 if (f > 0).sum() >= 3 else np.ones(len(p), bool)
    for _ in range(100):
        if active.sum() < 3 or np.ptp(p[active]) == 0:
            raise ForceError(f"group {group}: no pressure spread in the linear part ({int(active.sum())} samples)")
        coef, _, _ = _ols(p[active], f[active])
        new = coef[0] * p + coef[1] > 0
        if new.sum() < 3 or np.array_equal(new, active):
            break
        active = new
    pa, fa = p[active], f[active]
    coef, resid, X = _ols(pa, fa)
    n = len(pa)
    sse = float(resid @ resid)
    sst = float(((fa - fa.mean()) ** 2).sum())
    s2 = sse / (n - 2) if n > 2 else math.nan
    cov = s2 * np.linalg.inv(X.T @ X)
    return LineFit(group, float(coef[0]), float(coef[1]), 1.0 - sse / sst if sst > 0 else math.nan,
                   math.sqrt(s2), n, len(p), math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1]), float(cov[0, 1]), sse)


def compare_fits(data: ForceData, fits: list[LineFit]) -> list[dict]:
    """Pairwise group comparisons.

    For each pair: Welch's t test of equal slopes (Welch-Satterthwaite degrees of freedom), and
    the extra-sum-of-squares F test of one common line against one line per group. With more
    than two groups the F test across all of them is added (``a = b = "all"``).

    Args:
        data: the samples the fits were made on (their ``group`` labels).
        fits: one :func:`fit_hinge` per group.

    Returns:
        One dict per test: ``a``, ``b`` (the groups), ``test``, ``statistic``, ``p_value``, and
        ``dof`` for the t test.
    """
    from scipy import stats

    out = []
    by = {g.group: g for g in fits}

    def f_test(names):
        mask = np.isin(data.group, names)
        sep = [by[g] for g in names]
        sse_sep = sum(g.sse for g in sep)
        n_sep = sum(g.n for g in sep)
        # The common line on the union of the groups' linear parts.
        active = np.zeros(len(data.group), bool)
        for g in sep:
            active |= (data.group == g.group) & (g.slope * data.pressure_mpa + g.intercept > 0)
        _, resid, _ = _ols(data.pressure_mpa[active & mask], data.force_n[active & mask])
        sse_pool = float(resid @ resid)
        df1, df2 = 2 * (len(names) - 1), n_sep - 2 * len(names)
        if df2 <= 0 or sse_sep <= 0:
            return math.nan, math.nan
        F = ((sse_pool - sse_sep) / df1) / (sse_sep / df2)
        return float(F), float(stats.f.sf(F, df1, df2))

    for a, b in itertools.combinations(fits, 2):
        se = math.hypot(a.slope_se, b.slope_se)
        t = (a.slope - b.slope) / se if se > 0 else math.nan
        dof = se ** 4 / (a.slope_se ** 4 / (a.n - 2) + b.slope_se ** 4 / (b.n - 2)) if se > 0 else math.nan
        out.append({"a": a.group, "b": b.group, "test": "welch-t slope", "statistic": t, "dof": dof,
                    "p_value": float(2 * stats.t.sf(abs(t), dof)) if math.isfinite(t) else math.nan})
        F, pv = f_test([a.group, b.group])
        out.append({"a": a.group, "b": b.group, "test": "F common line", "statistic": F, "p_value": pv})
    if len(fits) > 2:
        F, pv = f_test([g.group for g in fits])
        out.append({"a": "all", "b": "all", "test": "F common line", "statistic": F, "p_value": pv})
    return out


def falling_force_notes(fits: list[LineFit], absolute: bool = False, pull_axis: str | None = None) -> list[str]:
    """One note per group whose force falls as the vacuum rises, or stays the same.

    A suction cup pulls harder the deeper the vacuum, so a negative slope means the pressure
    was read the wrong way round; the usual cause is an absolute-pressure sensor (the real
    rig's, in hPa) read as vacuum. A force that never changes (every reading 0 N, say) is a
    cup that held nothing or the wrong readings, whichever way the pressure is read. Such a fit
    holds nothing (``pressure_for`` is NaN).

    Args:
        fits: the groups' fits.
        absolute: the readings were taken as absolute pressures, so the note names ``--gauge``
            as the other reading instead of ``--absolute``.
        pull_axis: the wrench axis that carries the pull, where the force was read on another
            (:attr:`ForceData.pull_axis`): a side axis's slope is noise, so the note names
            that axis, not the pressure.

    Returns:
        The notes, one per falling group, in the order of ``fits``.
    """
    if pull_axis:
        why = (f"the force was read on a side axis of the wrench: give --force-axis {pull_axis} before judging the "
               "pressure")
    elif absolute:
        why = "the readings were taken as absolute pressure: a vacuum (gauge) sensor needs --gauge"
    else:
        why = "the readings were taken as vacuum: an absolute-pressure sensor needs --absolute"
    out = []
    for f in fits:
        if not math.isfinite(f.r2):  # every reading the same (R^2 has no variance to explain): nothing to turn round
            out.append(f"group {f.group}: the force stays at {f.intercept:.4g} N whatever the vacuum: the cup held "
                       "nothing, or these are not the pull's readings (check the force column or topic)")
        elif f.slope <= 0:
            out.append(f"group {f.group}: the force falls as the vacuum rises (slope {f.slope:.2f} N/MPa); {why}")
    return out


# the seals a suction cup for apples makes, as diameters (mm): a slope a (N/MPa) is the area
# (mm^2) the vacuum pulls on, so one outside these is read in a wrong unit (a force in kN taken
# as N, a pressure in kPa taken as Pa)
SEAL_DIAMETER_MM = (2.0, 100.0)


def seal_size_notes(fits: list[LineFit]) -> list[str]:
    """One note per rising group whose slope no suction cup gives: F = a p pulls on an area of
    a mm^2 (a in N/MPa), a seal ``2 sqrt(a / pi)`` mm across, outside
    :data:`SEAL_DIAMETER_MM` (a force in kN read as N gives a seal 32 times too narrow, a
    pressure in kPa read as Pa one 32 times too wide).

    Args:
        fits: the groups' fits.

    Returns:
        The notes, in the order of ``fits``.
    """
    lo, hi = SEAL_DIAMETER_MM
    out = []
    for f in fits:
        if math.isfinite(f.r2) and f.slope > 0:
            across = 2.0 * math.sqrt(f.slope / math.pi)
            if not lo <= across <= hi:
                out.append(f"group {f.group}: the force rises {f.slope:.6g} N per MPa, the pull on a seal {across:.3g} "
                           f"mm across, no suction cup's ({lo:g}-{hi:g} mm): is the force or the pressure in another "
                           "unit (--force-unit, --pressure-unit)?")
    return out


def fit_notes(fits: list[LineFit], absolute: bool = False, pull_axis: str | None = None) -> list[str]:
    """What the fits say of their readings.

    Args:
        fits, absolute, pull_axis: as :func:`falling_force_notes`.

    Returns:
        The notes of :func:`falling_force_notes`, then those of :func:`seal_size_notes`.
    """
    return falling_force_notes(fits, absolute, pull_axis) + seal_size_notes(fits)


def fit_force(data: ForceData, mass_g: float | None = None, accel: float = 0.0,
              safety: float = 1.0) -> tuple[dict, list[LineFit]]:
    """Fit every group, compare them, and (with ``mass_g``) the vacuum that holds that apple.

    Args:
        data: the samples (:func:`read_force_data`), vacuum in MPa and force in N.
        mass_g: the apple whose holding vacuum is wanted (g); None: no ``hold``.
        accel: the arm's acceleration on top of gravity (m/s^2).
        safety: the factor on the holding force.

    Returns:
        ``(doc, fits)``: the ``force_fit.json`` document and the :class:`LineFit` per group.
        With ``mass_g``, ``doc["hold"]`` gives each group's vacuum, the vacuum range its samples
        cover (``measured_mpa``) and :func:`extrapolated_hold_notes`.

    Raises:
        ForceError: a group that cannot be fitted; a mass or safety factor that is not a
            positive finite number, a mass no apple has (:func:`apple_cli.cup.size_problem`), or
            a negative or infinite acceleration.
    """
    from apple_cli.cup import hold_force_needed, size_problem

    if mass_g is not None:
        mass_g = require_number(mass_g, "mass (g)", ForceError, 0.0, above=True)
        problem = size_problem("weight_g", mass_g)
        if problem:
            raise ForceError(f"mass: {problem}")
    accel = require_number(accel, "acceleration (m/s^2)", ForceError, 0.0)
    safety = require_number(safety, "safety factor", ForceError, 0.0, above=True)
    groups = sorted(set(data.group.tolist()))
    fits = [fit_hinge(data.pressure_mpa[data.group == g], data.force_n[data.group == g], str(g)) for g in groups]
    doc = {"source": data.source, "pressure_unit_in": data.pressure_unit, "force_unit_in": data.force_unit,
           "model": "F = max(0, a p + b)",
           "groups": [f.as_dict() for f in fits], "comparisons": compare_fits(data, fits),
           "notes": data.notes + data.warnings + fit_notes(fits, data.absolute, data.pull_axis)}
    if mass_g is not None:
        need = hold_force_needed(mass_g, accel, safety)
        measured = {f.group: data.pressure_mpa[data.group == g] for f, g in zip(fits, groups)}
        measured = {name: [float(p.min()), float(p.max())] for name, p in measured.items()}
        pressures = {f.group: f.pressure_for(need) for f in fits}
        doc["hold"] = {"mass_g": mass_g, "accel_m_s2": accel, "safety": safety, "force_n": need,
                       "pressure_mpa": pressures, "measured_mpa": measured,
                       "notes": extrapolated_hold_notes(pressures, measured)}
    return doc, fits


def extrapolated_hold_notes(pressures: dict, measured: dict) -> list[str]:
    """One note per group whose holding vacuum lies outside the vacuum its pull test covered.

    The line is known only where it was measured: the paper's pull tests ran at 0.1-0.5 MPa,
    above the 0.04-0.06 MPa it sized the port for, where its zero crossing is itself an
    extrapolation.

    Args:
        pressures: group -> the vacuum (MPa) that holds the apple (NaN where none does).
        measured: group -> ``[lowest, highest]`` vacuum (MPa) among its samples.

    Returns:
        The notes, in the order of ``pressures``.
    """
    notes = []
    for group, p in pressures.items():
        lo, hi = measured[group]
        if math.isfinite(p) and not lo <= p <= hi:
            notes.append(f"group {group}: {p:.4f} MPa is {'below' if p < lo else 'above'} the {lo:.4g} to {hi:.4g} "
                         "MPa its pull test covered: the fitted line is extrapolated there")
    return notes


def hold_summary(hold: dict) -> str:
    """One line on a ``force_fit.json``'s ``hold``: each group's vacuum, marked where the line
    is extrapolated (``holding 319.9 g (3.137 N): object=apple 0.0817 MPa (extrapolated:
    measured 0.1 to 0.5 MPa), ...``; a ``hold`` written before ``measured_mpa`` has no marks).

    Args:
        hold: the ``hold`` entry of a ``force_fit.json`` document.

    Returns:
        The line.

    Raises:
        KeyError, TypeError, ValueError: a ``hold`` without the fields :func:`fit_force` writes.
    """
    said = []
    measured = hold.get("measured_mpa", {})
    for group, p in hold["pressure_mpa"].items():
        if p is None or not math.isfinite(p):
            said.append(f"{group} none")
            continue
        outside = ""
        if group in measured:
            lo, hi = (float(x) for x in measured[group])
            outside = "" if lo <= p <= hi else f" (extrapolated: measured {lo:.4g} to {hi:.4g} MPa)"
        said.append(f"{group} {float(p):.4f} MPa{outside}")
    return f"holding {float(hold['mass_g']):g} g ({float(hold['force_n']):.3f} N): " + ", ".join(said)


def force_report(doc: dict) -> str:
    """A readable report of a fit.

    Args:
        doc: the ``force_fit.json`` document (:func:`fit_force`).

    Returns:
        The text of ``force_fit.md`` (Markdown).
    """
    lines = ["# Suction force fit", "", f"Data: {doc['source']} ({doc['model']}, vacuum in MPa, force in N).", ""]
    lines += [f"- {n}" for n in doc["notes"]]
    lines += ["", "| group | slope (N/MPa) | 95% CI | intercept (N) | 95% CI | R^2 | threshold (MPa) | residual SD (N) | n |",
              "|---|---|---|---|---|---|---|---|---|"]
    for g in doc["groups"]:
        ci = g["ci95"]
        lines.append(f"| {g['group']} | {g['slope_n_per_mpa']:.2f} | {ci['slope_n_per_mpa'][0]:.2f} to "
                     f"{ci['slope_n_per_mpa'][1]:.2f} | {g['intercept_n']:.3f} | {ci['intercept_n'][0]:.3f} to "
                     f"{ci['intercept_n'][1]:.3f} | {g['r2']:.4f} | {g['threshold_mpa']:.4f} | "
                     f"{g['residual_sd_n']:.3f} | {g['n']} of {g['n_total']} |")
    if doc["comparisons"]:
        lines += ["", "## Group comparisons", "", "| a | b | test | p |", "|---|---|---|---|"]
        lines += [f"| {c['a']} | {c['b']} | {c['test']} | {c['p_value']:.3g} |" for c in doc["comparisons"]]
    if "hold" in doc:
        h = doc["hold"]
        lines += ["", f"## Holding {h['mass_g']:g} g", "",
                  f"Force needed {h['force_n']:.3f} N (accel {h['accel_m_s2']:g} m/s^2, safety {h['safety']:g}).", ""]
        lines += [f"- {g}: {p:.4f} MPa" if p is not None and math.isfinite(p) else
                  f"- {g}: none (its force does not rise with the vacuum)" for g, p in h["pressure_mpa"].items()]
        if h.get("notes"):
            lines += [""] + [f"Note: {n}." for n in h["notes"]]
    return "\n".join(lines) + "\n"


def plot_force(data: ForceData, fits: list[LineFit], fit_path: str | Path, box_path: str | Path) -> None:
    """``force_fit.png`` (points, fitted lines with 95 % bands) and ``force_box.png`` (force at
    each pressure level per group, like the paper's Fig. 7).

    Args:
        data: the samples.
        fits: one :func:`fit_hinge` per group of ``data``.
        fit_path, box_path: where the two figures go (PNG, written atomically).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import stats

    from apple_cli.fileio import atomic_output

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for i, fit in enumerate(fits):
        m = data.group == fit.group
        p, f = data.pressure_mpa[m], data.force_n[m]
        colour = f"C{i % 10}"
        ax.scatter(p, f, s=6, alpha=0.5, color=colour)
        grid = np.linspace(min(p.min(), fit.threshold if np.isfinite(fit.threshold) else p.min()), p.max(), 200)
        t = stats.t.ppf(0.975, max(fit.n - 2, 1))
        se = np.sqrt(fit.slope_se ** 2 * grid ** 2 + fit.intercept_se ** 2 + 2 * grid * fit.cov_ab)
        line = fit.slope * grid + fit.intercept
        ax.plot(grid, np.maximum(line, 0), color=colour,
                label=f"{fit.group}: F = {fit.slope:.2f} p {fit.intercept:+.2f} (R$^2$ {fit.r2:.3f})")
        ax.fill_between(grid, np.maximum(line - t * se, 0), np.maximum(line + t * se, 0), color=colour, alpha=0.2)
    ax.set_xlabel("vacuum (MPa)")
    ax.set_ylabel("force (N)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_output(fit_path, "wb") as fh:
        fig.savefig(fh, format="png", metadata={"Software": None})
    plt.close(fig)

    levels = np.unique(np.round(data.pressure_mpa, 4))
    if len(levels) > 10:  # continuous pressure: five equal-count bins
        edges = np.quantile(data.pressure_mpa, np.linspace(0, 1, 6))
        level_of = np.clip(np.searchsorted(edges, data.pressure_mpa, side="right") - 1, 0, 4)
        names = [f"{(edges[k] + edges[k + 1]) / 2:.3f}" for k in range(5)]
    else:
        level_of = np.searchsorted(levels, np.round(data.pressure_mpa, 4))
        names = [f"{x:g}" for x in levels]
    groups = [f.group for f in fits]
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    width = 0.8 / len(groups)
    for gi, g in enumerate(groups):
        boxes, pos = [], []
        for k in range(len(names)):
            sel = data.force_n[(data.group == g) & (level_of == k)]
            if sel.size:
                boxes.append(sel)
                pos.append(k + (gi - (len(groups) - 1) / 2) * width)
        bp = ax.boxplot(boxes, positions=pos, widths=width * 0.9, patch_artist=True, manage_ticks=False)
        for b in bp["boxes"]:
            b.set_facecolor(f"C{gi % 10}")
            b.set_alpha(0.6)
        ax.plot([], [], color=f"C{gi % 10}", lw=6, alpha=0.6, label=g)
    ax.set_xticks(range(len(names)), names)
    ax.set_xlabel("vacuum (MPa)")
    ax.set_ylabel("force (N)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    with atomic_output(box_path, "wb") as fh:
        fig.savefig(fh, format="png", metadata={"Software": None})
    plt.close(fig)
