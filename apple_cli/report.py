"""Batch summaries and figures across stage outputs (``apple-suction report``).

A report reads the folders the stages wrote: a detect output (``detections.csv``,
``camera.json``), a regions output (``regions.csv``, ``*.pick.json``, ``*.regions.ply``), a
design-cup output (``cup_design.json``) and a fit-force output (``force_fit.json``), recognised
by what they hold.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from apple_cli.errors import AppleSuctionError, one_line
from apple_cli.fileio import read_csv_rows
from apple_cli.imagecodec import read_image, read_photo, unreadable
from apple_cli.inputkind import STAGE_MARKERS, kind_note
from apple_cli.stage_tables import SUMMARY_COLUMNS


class ReportError(AppleSuctionError):
    """Nothing to report on."""


@dataclass
class StageOutputs:
    """The stage folders found among a report's inputs.

    Attributes:
        detect, regions, cup, force: the folders of each stage (a folder may be in several).
        recordings: each detect folder's ``camera.json`` recordings by name (read once, by
            :func:`find_outputs`).
        detections: each detect folder's ``detections.csv`` rows.
    """

    detect: list[Path] = field(default_factory=list)
    regions: list[Path] = field(default_factory=list)
    cup: list[Path] = field(default_factory=list)
    force: list[Path] = field(default_factory=list)
    recordings: dict[Path, dict[str, dict]] = field(default_factory=dict)
    detections: dict[Path, list[dict]] = field(default_factory=dict)


def find_outputs(folders, error: type[Exception] = ReportError) -> StageOutputs:
    """Sort folders by the files they hold (a folder may hold several stages), and read each
    detect folder's ``camera.json`` and ``detections.csv``.

    Args:
        folders: the stage output folders.
        error: the exception class to raise (``export-mcap`` raises its own).

    Returns:
        The :class:`StageOutputs`.

    Raises:
        error: a path that is not a folder, no stage output at all, a ``camera.json`` or
            ``detections.csv`` that does not read, or two folders whose outputs would be taken
            for one (:func:`require_distinct`).
    """
    from apple_cli.detect.stage import read_camera_recordings, read_detections

    found = StageOutputs()
    for f in map(Path, folders):
        if not f.exists():
            raise error(f"{f}: no such file or folder")
        if not f.is_dir():  # a recording or a cloud, say: named with the commands that read it
            what = "not a folder of stage outputs"
            raise error(f"{f}: {kind_note(f, what) or what}")
        hit = False
        for attr, _, marker in STAGE_MARKERS:
            if (f / marker).is_file():
                getattr(found, attr).append(f)
                hit = True
        if not hit:
            markers = ", ".join(m for _, _, m in STAGE_MARKERS)
            raise error(f"{f}: {kind_note(f, 'no stage output') or f'holds none of {markers}'}")
    found.recordings = {det: read_camera_recordings(det, error) for det in found.detect}
    found.detections = {det: read_detections(det, error) for det in found.detect}
    require_distinct(found, error)
    return found


def require_distinct(outputs: StageOutputs, error: type[Exception] = ReportError) -> None:
    """Refuse detect folders that hold recordings of one name, and regions folders that label
    clouds of one name (two detect runs of the same recordings, two methods over one detect
    output): reports and exports key their rows, figures and frames by those names, and would
    merge the two runs as one.

    Args:
        outputs: what :func:`find_outputs` found.
        error: the exception class to raise.

    Raises:
        error: naming both folders and the name they share.
    """
    holder: dict[str, Path] = {}
    for det in outputs.detect:
        for name in outputs.recordings[det]:
            if holder.setdefault(name, det) != det:
                raise error(f"{holder[name]} and {det} both hold a recording named {name}: give them to "
                                  "separate runs")
    holder = {}
    for reg in outputs.regions:
        for pick in sorted(reg.glob("*.pick.json")):
            name = pick.name[:-len(".pick.json")]
            if holder.setdefault(name, reg) != reg:
                raise error(f"{holder[name]} and {reg} both label a cloud named {name}: give them to "
                                  "separate runs")


@dataclass
class BatchSummary:
    """What a report says of its stage folders, before anything is written: the folders, one
    row per recording (``SUMMARY_COLUMNS``) and the lines on warnings, cup designs and force fits
    (:func:`summarise_batch`).

    Attributes:
        outputs: the stage folders.
        rows: one per recording.
        notes: the lines on warnings, cup designs and force fits.
    """

    outputs: StageOutputs
    rows: list[dict]
    notes: list[str]

    def headline(self) -> str:
        """``"2 recording(s), 14 detection(s), 14 cloud(s), 14 pick(s) ok."``: the recordings and
        detections where a detect output was given, the picks where a regions output was; empty
        without rows."""
        if not self.rows:
            return ""
        recordings = [r for r in self.rows if r["apples"] is not None]
        said = ([f"{len(recordings)} recording(s)", f"{sum(r['apples'] for r in recordings)} detection(s)"]
                if self.outputs.detect else [])
        said.append(f"{sum(r['clouds'] for r in self.rows)} cloud(s)")
        if self.outputs.regions:
            said.append(f"{sum(r['picks_ok'] or 0 for r in self.rows)} pick(s) ok")
        return ", ".join(said) + "."

    def as_dict(self) -> dict:
        """Plain values, for JSON: ``stages`` (each kind's folders), ``rows`` and ``notes`` (the
        note lines without the blank ones)."""
        stages = {kind: [str(p) for p in getattr(self.outputs, kind)] for kind, _, _ in STAGE_MARKERS}
        return {"stages": {k: v for k, v in stages.items() if v}, "rows": self.rows,
                "notes": [line for line in self.notes if line]}


def summarise_batch(folders) -> BatchSummary:
    """Read a batch's stage folders as ``report`` does, writing nothing (``info`` on a stage
    folder prints it).

    Args:
        folders: the stage output folders.

    Returns:
        The folders found, the rows and the notes.

    Raises:
        ReportError: see :func:`find_outputs`; a stage file that cannot be read (named).
        PlyError: a detect cloud that cannot be read.
    """
    outputs = find_outputs(folders)
    return BatchSummary(outputs, summarise(outputs), _stage_notes(outputs))


def _optional_float(cell: str) -> float | None:
    return float(cell) if cell else None


def _optional_int(cell: str) -> int | None:
    return int(cell) if cell else None


def read_summary(folder: str | Path) -> list[dict]:
    """The rows of a report's ``summary.csv``, typed as :func:`summarise` gives them (an empty
    cell is None, and so is a column that a report of an earlier version did not write).

    Args:
        folder: the report output folder.

    Returns:
        One dict per row (``SUMMARY_COLUMNS``).

    Raises:
        ReportError: the table is missing, cut short, lacks the recording or clouds column, or
            has a cell that is not a number where one belongs (named).
    """
    counts = {"frames", "apples", "clouds", "picks_ok", "picks_full_clearance", "picks_no_suitable_region",
              "picks_too_few_points", "picks_corridor_blocked", "apples_tracked"}
    parse = {c: _optional_int if c in counts else _optional_float for c in SUMMARY_COLUMNS[1:]}
    rows = read_csv_rows(Path(folder) / "summary.csv", ReportError, required=("recording", "clouds"), parse=parse)
    return [{c: row.get(c) for c in SUMMARY_COLUMNS} for row in rows]


def summarise(outputs: StageOutputs) -> list[dict]:
    """One row per recording (``SUMMARY_COLUMNS``).

    Args:
        outputs: what :func:`find_outputs` found.

    Returns:
        The rows, by recording.

    Raises:
        ReportError: a stage file that cannot be read (named).
        PlyError: a detect cloud that cannot be read.
    """
    from apple_cli.clouds import apple_size
    from apple_cli.detect.stage import mask_frames
    from apple_cli.ply import read_ply

    picks: dict[str, dict] = {}
    source: dict[str, Path] = {}
    for reg in outputs.regions:
        for row in read_csv_rows(reg / "regions.csv", ReportError, required=("cloud", "status", "suitable_fraction"),
                                 parse={"suitable_fraction": _optional_float, "noise_mm": _optional_float}):
            picks[row["cloud"]] = row
            source[row["cloud"]] = reg
    rows = []
    seen: set[str] = set()
    for det in outputs.detect:
        for name in outputs.recordings[det]:
            mine = [r for r in outputs.detections[det] if r.get("recording", name) == name]
            frames = len(mask_frames(det, name))
            sizes = [apple_size(read_ply(det / r["cloud"]).points)[0] for r in mine if r["cloud"]]
            sizes = [s for s in sizes if np.isfinite(s)]
            clouds = [Path(r["cloud"]).name for r in mine if r["cloud"]]
            seen.update(clouds)
            rows.append({"recording": name, "frames": frames, "apples": len(mine),
                         "apples_per_frame": round(len(mine) / frames, 3) if frames else None,
                         "diameter_mm_mean": round(float(np.mean(sizes)), 2) if sizes else None,
                         "diameter_mm_min": round(float(np.min(sizes)), 2) if sizes else None,
                         "diameter_mm_max": round(float(np.max(sizes)), 2) if sizes else None,
                         **_pick_columns(clouds, picks)})
    # clouds labelled without their detect output: one row per recording the clouds name (their
    # PLY's source), with what the regions stage knows, and one per regions folder for clouds
    # that name none (PLY/PCD files from elsewhere)
    alone: dict[tuple[Path, str], list[str]] = {}
    for cloud, reg in source.items():
        if cloud not in seen:
            alone.setdefault((reg, picks[cloud].get("recording") or ""), []).append(cloud)
    folders_of = Counter(name for _, name in alone)
    for reg in outputs.regions:
        named = [(name, clouds) for (r, name), clouds in alone.items() if r == reg]
        for name, clouds in sorted(named, key=lambda item: item[0] == ""):  # in their first cloud's order
            label = f"{name} (regions only)" if name else f"{reg} (regions only)"
            if name and folders_of[name] > 1:
                label = f"{name} (regions only, {reg})"
            rows.append({"recording": label, "frames": None, "apples": None,
                         "apples_per_frame": None, "diameter_mm_mean": None, "diameter_mm_min": None,
                         "diameter_mm_max": None, **_pick_columns(clouds, picks)})
    return rows


def _pick_columns(clouds: list[str], picks: dict[str, dict]) -> dict:
    mine = [picks[c] for c in clouds if c in picks]
    if not mine:  # no regions output given labels these clouds: no picks to count, rather than none made
        return {"clouds": len(clouds), **{k: None for k in SUMMARY_COLUMNS[SUMMARY_COLUMNS.index("clouds") + 1:]}}
    fracs = [p["suitable_fraction"] for p in mine if p["suitable_fraction"] is not None]
    noise = [p["noise_mm"] for p in mine if p.get("noise_mm") is not None]   # robust only
    status = [p["status"] for p in mine]
    return {"clouds": len(clouds), "suitable_fraction_mean": round(float(np.mean(fracs)), 4) if fracs else None,
            "picks_ok": status.count("ok"),
            # regions.csv from before 0.2.3 lacks the column: not counted, rather than counted as relaxed
            "picks_full_clearance": (sum(p["full_clearance"] == "1" for p in mine)
                                     if all("full_clearance" in p for p in mine) else None),
            "picks_no_suitable_region": status.count("no-suitable-region"),
            "picks_too_few_points": status.count("too-few-points"),
            "noise_mm_median": round(float(np.median(noise)), 4) if noise else None,
            # picks whose tool path runs into another apple of the frame (before 0.2.9: no column)
            "picks_corridor_blocked": (sum(p["corridor_clear"] == "0" for p in mine)
                                       if all("corridor_clear" in p for p in mine) else None),
            # apples.csv's rows: the apples followed over the frames, and each cloud without a
            # number an apple of its own (before 0.2.13: no column)
            "apples_tracked": (len({(p["recording"], p["track"]) for p in mine if p["track"]})
                               + sum(not p["track"] for p in mine) if all("track" in p for p in mine) else None)}


def write_report(folders, out: str | Path, figures: bool = True, log=None) -> dict:
    """Write ``OUT/summary.csv``, ``OUT/summary.md`` and (with ``figures``) one PNG per recording
    under ``OUT/figures/``.

    Args:
        folders: the stage output folders (detect, regions, design-cup, fit-force; a folder
            may hold several; :func:`find_outputs`).
        out: the report folder (created when missing).
        figures: draw one figure per recording.
        log: called with a line for each recording that gets no figure because it can no
            longer be read (:func:`recording_figure`); None: said nowhere.

    Returns:
        ``{"rows", "figures"}``.

    Raises:
        ReportError: see :func:`find_outputs`; a stage file that cannot be read (named). Then
            nothing is written: the files of a report replace the old ones only all together.
    """
    from apple_cli.fileio import atomic_path

    out = Path(out)
    batch = summarise_batch(folders)
    outputs = batch.outputs
    made = []
    # every file goes to a temporary name first and all are renamed at the end: a stage file
    # that fails halfway through the figures leaves none of this run's files behind
    with contextlib.ExitStack() as commit:
        def put(path: Path, data: bytes) -> None:
            commit.enter_context(atomic_path(path)).write_bytes(data)

        if figures:
            for det in outputs.detect:
                for name, cam in outputs.recordings[det].items():
                    png = recording_figure(det, name, outputs.regions, cam, outputs.detections[det], log)
                    if png is not None:
                        made.append(out / "figures" / f"{name}.png")
                        put(made[-1], png)
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
        w.writeheader()
        for r in batch.rows:
            w.writerow({k: "" if v is None else v for k, v in r.items()})
        put(out / "summary.csv", buf.getvalue().encode("utf-8"))
        put(out / "summary.md", _markdown(batch, made, out).encode("utf-8"))
    return {"rows": batch.rows, "figures": made}


def _stage_notes(outputs: StageOutputs) -> list[str]:
    """The summary's lines on what ``detect`` and ``regions`` warned of, the cup designs and
    the force fits.

    Raises:
        ReportError: a ``camera.json``, ``pick.json``, ``cup_design.json`` or ``force_fit.json``
            without the fields used here.
    """
    from apple_cli.detect.stage import fuse_warning, repeated_recordings
    from apple_cli.fileio import content_errors, read_json
    from apple_cli.force import hold_summary
    from apple_cli.pipeline import cloud_stem, read_pick

    lines = []
    for det in outputs.detect:
        said = []
        with content_errors(det / "camera.json", ReportError):
            for name, cam in outputs.recordings[det].items():
                said += [f"- {name}: {text}" for text in (cam.get("note"), fuse_warning(cam)) if text]
        said += [f"- {text}" for text in repeated_recordings(outputs.detections[det])]
        if said:
            lines += ["", f"Warnings ({det}):"] + said
    labelled: dict[Path, tuple[float, float]] = {}  # the cup (rim, lip; mm) each regions folder labelled for
    held = {name for det in outputs.detect for name in outputs.recordings[det]}
    for reg in outputs.regions:
        said = []
        elsewhere: dict[str, int] = {}  # clouds detect cut from recordings no detect folder given holds
        for row in read_csv_rows(reg / "regions.csv", ReportError, required=("cloud",)):
            pick = reg / f"{cloud_stem(Path(row['cloud']))}.pick.json"
            if pick.is_file():
                doc = read_pick(pick, ReportError)
                said += [f"- {row['cloud']}: {text}" for text in doc.get("warnings", [])]
                source = doc.get("source") if isinstance(doc.get("source"), dict) else {}
                if outputs.detect and isinstance(source.get("recording"), str) and source["recording"] not in held:
                    elsewhere[source["recording"]] = elsewhere.get(source["recording"], 0) + 1
                if reg not in labelled:  # one run labels for one cup
                    with content_errors(pick, ReportError):
                        labelled[reg] = (float(doc["cup"]["diameter_mm"]), float(doc["cup"]["curvature_mm"]))
        if elsewhere:
            names = ", ".join(f"{name} ({n})" for name, n in sorted(elsewhere.items()))
            said.append(f"- {sum(elsewhere.values())} cloud(s) cut by detect from recordings that no detect output "
                        f"given holds, {names}: counted as regions only (give the detect folder they were cut from)")
        if said:
            lines += ["", f"Warnings ({reg}):"] + said
    for cup in outputs.cup:
        path = cup / "cup_design.json"
        with content_errors(path, ReportError):
            rec = read_json(path, ReportError)["recommended"]
            port, rim, lip = (float(rec[k]) for k in ("port_diameter_mm", "rim_diameter_mm", "curvature_radius_mm"))
        lines += ["", f"Cup recommendation ({cup}): port d_s {port:g} mm, rim D_s {rim:g} mm, lip R_vs {lip:g} mm."]
        # the labels hold for the cup regions was given: another cup seals elsewhere
        lines += [f"- {reg} labelled for a rim of {d:g} mm and a lip of {r:g} mm, not this cup's: rerun regions "
                  f"--cup-diameter-mm {rim:g} --cup-curvature-mm {lip:g} for its seals and picks"
                  for reg, (d, r) in labelled.items() if not (math.isclose(d, rim) and math.isclose(r, lip))]
    for force in outputs.force:
        path = force / "force_fit.json"
        with content_errors(path, ReportError):
            doc = read_json(path, ReportError)
            groups = [(str(g["group"]), float(g["slope_n_per_mpa"]), float(g["intercept_n"]), float(g["r2"]))
                      for g in doc["groups"]]
            hold = [f"- {hold_summary(doc['hold'])}"] if "hold" in doc else []
        lines += ["", f"Force fit ({force}):"]
        lines += [f"- {group}: F = {slope:.2f} p {intercept:+.3f} N, R^2 {r2:.4f}" for group, slope, intercept, r2 in groups]
        lines += hold
    return lines


def _markdown(batch: BatchSummary, figures, out: Path) -> str:
    lines = ["# apple-suction batch summary", ""]
    if batch.rows:
        lines += [batch.headline(), "", "| " + " | ".join(SUMMARY_COLUMNS) + " |", "|" + "---|" * len(SUMMARY_COLUMNS)]
        lines += ["| " + " | ".join("" if r[k] is None else str(r[k]) for k in SUMMARY_COLUMNS) + " |"
                  for r in batch.rows]
    lines += batch.notes
    if figures:
        lines += ["", "## Figures", ""] + [f"![{p.stem}]({p.relative_to(out)})" for p in figures]
    return "\n".join(lines) + "\n"


def recording_figure(detect_dir: Path, name: str, region_dirs, camera: dict | None = None,
                     detections: list[dict] | None = None, log=None) -> bytes | None:
    """The first frame of a recording: colour image with masks and boxes, and its labelled
    clouds seen from the camera (green suitable, red not) with the pick arrows; for a photo,
    its boxes and masks alone.

    Args:
        detect_dir: the detect output folder.
        name: the recording's name there.
        region_dirs: regions output folders to take the labelled clouds and picks from.
        camera, detections: the recording's ``camera.json`` entry and the folder's detections,
            when the caller has read them already (else they are read here).
        log: called with a line when the recording or photo cannot be read (moved since
            ``detect``).

    Returns:
        The figure as PNG bytes; None when the recording or its first frame cannot be read.

    Raises:
        ReportError: a stage file that cannot be read (named).
    """
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from apple_cli.camera import Intrinsics
    from apple_cli.detect.stage import mask_frames, read_camera_recordings, read_detections
    from apple_cli.recordings import RecordingError, open_recording

    camera = camera or read_camera_recordings(detect_dir, ReportError)[name]
    if detections is None:
        detections = read_detections(detect_dir, ReportError)
    masks = mask_frames(detect_dir, name)
    photo = bool(camera.get("image"))  # its boxes and masks alone: no depth, no clouds
    if not masks or not (photo or "color_intrinsics" in camera):
        return None
    index, mask = next(iter(masks.items()))
    if photo:
        color, said = read_photo(camera["path"])
        if color is None:  # moved or changed since detect, as a recording may be
            if log:
                log(f"no figure of {name}: " + unreadable(f"{camera['path']}: not a readable image", said))
            return None
    else:
        try:
            with open_recording(camera["path"]) as rec:
                frame = next(iter(rec.frames(index, index + 1)), None)
        except (RecordingError, OSError) as exc:
            if log:
                log(f"no figure of {name}: {one_line(exc)}")
            return None
        if frame is None:
            return None
        color = frame.color
    labels, said = read_image(mask, cv2.IMREAD_UNCHANGED)
    if labels is None or labels.ndim != 2 or labels.shape != color.shape[:2]:
        raise ReportError(unreadable(f"{mask}: not a label image of the frame's size {color.shape[1]}x"
                                     f"{color.shape[0]}", said))
    rows = [r for r in detections if r.get("recording", name) == name and r["frame"] == index]
    h, w = labels.shape
    if photo:  # one panel, as wide as the two of a recording, in the photo's aspect
        fig, a = plt.subplots(1, 1, figsize=(12, 12 * h / w + 0.6), dpi=100)
        b = None
    else:
        fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.8), dpi=100)
    overlay = color.astype(float) / 255.0
    tint = plt.cm.tab10(np.arange(10))[:, :3]
    for k in range(1, int(labels.max()) + 1):
        sel = labels == k
        overlay[sel] = 0.55 * overlay[sel] + 0.45 * tint[(k - 1) % 10]
    a.imshow(overlay)
    for r in rows:
        # clipped to the image: a box edited far outside it would overflow the text renderer
        x1, x2 = np.clip([r["x1"], r["x2"]], 0, w)
        y1, y2 = np.clip([r["y1"], r["y2"]], 0, h)
        a.add_patch(plt.Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, color="yellow", lw=1))
        a.text(x1, y1 - 3, f"{r['apple']} {r['score']:.2f}", color="yellow", fontsize=7)
    a.set_title(f"{name} frame {index}: detections and masks")
    a.axis("off")
    if b is not None:
        _regions_panel(b, rows, region_dirs, Intrinsics.from_dict(camera["color_intrinsics"]), color.shape)
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png", metadata={"Software": None})
    plt.close(fig)
    return png.getvalue()


def _regions_panel(b, rows: list[dict], region_dirs, intr, shape) -> None:
    """The figure's right panel: the frame's labelled clouds seen from the camera (green suitable,
    red not) and each pick's approach; ``intr`` (read_camera_recordings checked it) projects them.

    Raises:
        ReportError: a regions cloud or pick that cannot be read (named).
    """
    from apple_cli.pipeline import read_pick, read_regions_cloud

    b.imshow(np.full(shape, 235, np.uint8))
    for r in rows:
        if not r["cloud"]:
            continue
        stem = Path(r["cloud"]).name[:-4]
        for reg in region_dirs:
            ply, pick = Path(reg) / f"{stem}.regions.ply", Path(reg) / f"{stem}.pick.json"
            if ply.is_file():
                cloud = read_regions_cloud(ply, ReportError)
                uv = intr.project(cloud.points)
                b.scatter(uv[:, 0], uv[:, 1], s=3, c=cloud.colors / 255.0, marker="s", linewidths=0)
                doc = read_pick(pick, ReportError) if pick.is_file() else {}
                if doc.get("status") == "ok":
                    p = np.asarray(doc["position"])
                    tip = intr.project(np.array([p - 0.04 * np.asarray(doc["approach"]), p]))
                    b.plot(*tip[1], marker="o", ms=5, mfc="none", mec="blue")
                    b.annotate("", xy=tip[1], xytext=tip[0], arrowprops={"arrowstyle": "->", "color": "blue", "lw": 1.5})
                break
    b.set_xlim(0, intr.width)
    b.set_ylim(intr.height, 0)
    b.set_title("suction regions (green suitable, red not), pick and approach (blue)")
    b.axis("off")
