"""Synthetic packing-table scenes with ground truth (see :func:`apple_cli.synth.scene.render_scene`)."""

from apple_cli.synth.scene import SynthError, d435_intrinsics, make_scene, render_scene, write_scene

__all__ = ["SynthError", "d435_intrinsics", "make_scene", "render_scene", "write_scene"]
