"""``apple-suction train-detector DATA -o FILE``: fine-tune a one-class YOLO on apples."""

from __future__ import annotations

import click

from apple_cli.cli.options import FiniteFloatRange, label_class_option, net_size, progress
from apple_cli.detect.train import MAX_SEED, train_detector


@click.command("train-detector", short_help="Fine-tune the apple YOLO on a YOLO-format folder.")
@click.argument("data", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Model file to write (.safetensors, float16, or Darknet .weights); its .cfg, .names and a "
                   ".json training record are written beside it.")
@click.option("--cfg", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Darknet cfg of the architecture (default weights/yolov3-tiny.cfg), made one-class.")
@click.option("--init", default="coco-tiny", show_default=True,
              help="coco-tiny (official COCO weights), none (random) or a model file.")
@click.option("--epochs", default=12, show_default=True, type=click.IntRange(min=1),
              help="Passes over the training images.")
@click.option("--img", default=320, show_default=True, type=click.IntRange(min=32), callback=net_size,
              help="Net input size (x32).")
@click.option("--batch", default=16, show_default=True, type=click.IntRange(min=1), help="Images per step.")
@click.option("--lr", default=1e-3, show_default=True, type=FiniteFloatRange(min=0, min_open=True),
              help="Peak learning rate (Adam; one epoch of warm-up, then cosine decay).")
@click.option("--anchors", default="auto", show_default=True, type=click.Choice(["auto", "cfg"]),
              help="auto: k-means (1 - IoU) on the training boxes; cfg: keep the cfg's.")
@click.option("--freeze", default=None, type=click.IntRange(min=0),
              help="Leading cfg blocks kept fixed (default 9 from COCO, else 0).")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, MAX_SEED), help="Same seed, same model.")
@click.option("--resume", is_flag=True, help="Continue from OUTPUT.ckpt.safetensors.")
@label_class_option
def command(data, output, cfg, init, epochs, img, batch, lr, anchors, freeze, seed, resume, label_class):
    """Train on a YOLO-format folder (images/ + labels/*.txt, normalised cx cy w h, or polygons
    taken by their boxes), e.g. the output of `apple-suction synth DIR --format yolo`. A
    checkpoint is written after every epoch."""
    record = train_detector(data, output, cfg, init, epochs, img, batch, anchors, seed, lr, resume,
                            progress=lambda it, label: progress(it, label), log=lambda m: click.echo(m, err=True),
                            freeze=freeze, label_classes=label_class or None)
    click.echo(f"trained {record['epochs']} epoch(s) on {record['images']} image(s) in {record['seconds']} s "
               f"-> {output}")
