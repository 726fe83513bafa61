"""The columns of the tables the stages write, in order: a contract, since other tools read
them (``detect``'s ``detections.csv``, ``regions``' ``regions.csv`` and ``apples.csv``,
``report``'s ``summary.csv``). A leaf module, so that :mod:`apple_cli.inputkind` knows such a
table given where another is wanted.
"""

from __future__ import annotations

# detections.csv: the contract's columns, then the recording's name (which input a row came from)
DETECTION_COLUMNS = ["frame", "stamp_ns", "apple", "x1", "y1", "x2", "y2", "score", "n_points", "cloud",
                     "recording"]

# regions.csv: one row per cloud
REGIONS_COLUMNS = ["cloud", "status", "n_points", "suitable_fraction", "x", "y", "z", "ux", "uy", "uz",
                   "radius_mm", "margin_mm", "method", "noise_mm", "full_clearance",
                   # the whole pose, for a planner that reads the table: the orientation, and the pose
                   # in the robot base frame when regions had --camera-to-base (else empty)
                   "qx", "qy", "qz", "qw", "base_x", "base_y", "base_z", "base_ux", "base_uy", "base_uz",
                   "base_qx", "base_qy", "base_qz", "base_qw",
                   # where the cloud came from (a detect cloud's source; else empty): the stamp is
                   # what a tf lookup or a conveyor's travel since the picture needs
                   "recording", "frame", "apple", "stamp_ns",
                   # the tf name of the frame of the base_ columns, when the calibration gave one
                   "base_frame",
                   # 1/0: the tool's path is clear of the frame's other apples (empty: not checked)
                   "corridor_clear",
                   # which apple of its recording the cloud shows, the same in every frame
                   # (apples.csv's; empty for a cloud without a recording)
                   "track"]

# apples.csv: one row per apple followed over its recording's frames (apple_cli.tracks), then
# the regions.csv columns of the pick chosen for it
APPLES_COLUMNS = ["recording", "track", "frames_seen", "first_frame", "last_frame", "pick_spread_mm",
                  *(c for c in REGIONS_COLUMNS if c not in ("recording", "track")),
                  # how fast the apple moves (m/s: its sphere centre against the frames' stamps, over
                  # its latest sightings on one line, apple_cli.tracks.apple_velocity), in the camera
                  # frame and, with --camera-to-base, the base frame: where a belt will have taken the
                  # pick by the time the robot gets there
                  "vx", "vy", "vz", "base_vx", "base_vy", "base_vz"]

# summary.csv: one row per recording
SUMMARY_COLUMNS = ["recording", "frames", "apples", "apples_per_frame", "diameter_mm_mean", "diameter_mm_min",
                   "diameter_mm_max", "clouds", "suitable_fraction_mean", "picks_ok", "picks_full_clearance",
                   "picks_no_suitable_region", "picks_too_few_points", "noise_mm_median", "picks_corridor_blocked",
                   # the apples the clouds show, each followed over its frames (apples.csv's rows)
                   "apples_tracked"]
