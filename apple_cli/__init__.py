"""apple-suction: pick apples with a vacuum cup from RealSense recordings.

The data flows one way: recording -> frames -> detections and masks -> apple clouds
-> suction regions and pick poses. Each stage is a library module; :mod:`apple_cli.cli`
is a thin command-line layer over them.
"""

__version__ = "0.2.22"
