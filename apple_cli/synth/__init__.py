"""Synthetic packing-table scenes with ground truth (see :func:`apple_cli.synth.scene.render_scene`)."""

from apple_cli.synth.scene import SynthError, make_scene, render_scene, write_scene

__all__ = ["SynthError", "make_scene", "render_scene", "write_scene"]
