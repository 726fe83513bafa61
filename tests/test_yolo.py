"""The Darknet port: cfg parsing, parameter counts, .weights round trips, decode, NMS, the COCO
tiny weights on a rendered apple, and a few training steps."""

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from apple_cli.detect.darknet import (DarknetError, YoloLayer, load_cfg, parse_cfg_text, read_darknet_weights,
                                      write_darknet_weights)
from apple_cli.detect.yolo import (WEIGHTS_DIR, YoloDetector, box_iou, coco_tiny_files, letterbox, nms,
                                   postprocess)

TINY = WEIGHTS_DIR / "yolov3-tiny.cfg"
FULL = WEIGHTS_DIR / "yolov3.cfg"


def test_parameter_counts_of_the_official_cfgs():
    assert load_cfg(TINY).weights_count() == 8_858_734
    full = load_cfg(FULL)
    assert full.weights_count() == 62_001_757
    with torch.no_grad():
        heads = load_cfg(TINY).eval()(torch.zeros(1, 3, 416, 416))
    assert [tuple(h.shape) for h in heads] == [(1, 3, 13, 13, 85), (1, 3, 26, 26, 85)]
    # the official file is exactly header + count floats
    _, weights = coco_tiny_files()
    assert weights.stat().st_size == 20 + 4 * 8_858_734


def test_random_weights_round_trip_bit_exact(tmp_path):
    torch.manual_seed(0)
    a = load_cfg(TINY)
    for m in a.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            torch.nn.init.uniform_(m.running_mean, -1, 1)
            torch.nn.init.uniform_(m.running_var, 0.5, 2)
            torch.nn.init.uniform_(m.bias, -1, 1)
    write_darknet_weights(a, tmp_path / "a.weights", seen=123456789012)
    b = load_cfg(TINY)
    header = read_darknet_weights(b, tmp_path / "a.weights")
    assert header == {"major": 0, "minor": 2, "revision": 0, "seen": 123456789012}
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert ka == kb and torch.equal(va, vb), ka
    write_darknet_weights(b, tmp_path / "b.weights", seen=123456789012)
    assert (tmp_path / "a.weights").read_bytes() == (tmp_path / "b.weights").read_bytes()
    # an old header (major*10+minor < 2) has a 32-bit seen
    write_darknet_weights(b, tmp_path / "old.weights", seen=7, version=(0, 1, 0))
    assert (tmp_path / "old.weights").stat().st_size == 16 + 4 * 8_858_734
    assert read_darknet_weights(load_cfg(TINY), tmp_path / "old.weights")["seen"] == 7


def test_one_float_short_is_refused_with_both_counts(tmp_path):
    _, weights = coco_tiny_files()
    short = tmp_path / "short.weights"
    short.write_bytes(weights.read_bytes()[:-4])
    with pytest.raises(DarknetError) as err:
        read_darknet_weights(load_cfg(TINY), short)
    msg = str(err.value)
    assert str(short) in msg and "8,858,733" in msg and "8,858,734" in msg
    # bytes that are no whole float: a count rounded from them read "holds 8,858,734 floats ...
    # needs 8,858,734"
    padded = tmp_path / "padded.weights"
    padded.write_bytes(weights.read_bytes() + b"\0\0\0")
    with pytest.raises(DarknetError, match=r"holds 8,858,734 floats and 3 byte\(s\) after its header but .* "
                                           r"needs 8,858,734 floats: longer than its weights, or the weights of another cfg"):
        read_darknet_weights(load_cfg(TINY), padded)
    cut = tmp_path / "cut.weights"
    cut.write_bytes(weights.read_bytes()[:-6])
    with pytest.raises(DarknetError, match=r"holds 8,858,732 floats and 2 byte\(s\) .*: cut short, or the weights of another cfg"):
        read_darknet_weights(load_cfg(TINY), cut)
    with pytest.raises(DarknetError, match="too short"):
        (tmp_path / "tiny.weights").write_bytes(b"\0" * 10)
        read_darknet_weights(load_cfg(TINY), tmp_path / "tiny.weights")


@pytest.mark.parametrize("text,msg", [
    ("[convolutional]\nfilters=3\n", "first section must be"),
    ("[net]\n[dropout]\n", "unsupported section"),
    ("[net]\nwidth=32\n[convolutional]\nfilters=abc\nsize=3\n", "not a number"),
    ("[net]\n[convolutional]\nfilters=18\nsize=1\n[route]\nlayers=5\n[yolo]\nmask=0\nanchors=1,1\nclasses=1\n",
     "points outside"),
    ("[net]\n[convolutional]\nfilters=8\nsize=1\n", "no \\[yolo\\]"),
])
def test_bad_cfgs(text, msg):
    from apple_cli.detect.darknet import Darknet

    with pytest.raises(DarknetError, match=msg) as err:
        Darknet(parse_cfg_text(text, "bad.cfg"), "bad.cfg")
    assert str(err.value).startswith("bad.cfg: "), err.value  # every message names the file


def tiny_cfg_lines_changed(folder, name, change):
    """weights/yolov3-tiny.cfg with ``change(lines)`` applied, written as ``folder/name``."""
    lines = TINY.read_text().splitlines()
    change(lines)
    path = folder / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_cfg_that_does_not_fit_its_input_size_names_the_layer(tmp_path):
    # the 3x3 convolution after the stride-1 maxpool, its pad=1 gone: at 64 (a 2x2 map there)
    # the kernel is larger than the map; at 320 the map shrinks from 10 to 8, and the upsampled
    # 16 no longer matches the 20 it is routed with
    from apple_cli.detect.darknet import Darknet
    from apple_cli.detect.train import train_detector
    from apple_cli.detect.yolo import YoloDetector, save_safetensors
    from apple_cli.synth.scene import write_yolo_sample

    def drop_pad(lines):
        at = lines.index("filters=1024")
        assert lines[at + 1:at + 4] == ["size=3", "stride=1", "pad=1"]
        del lines[at + 3]

    cfg = tiny_cfg_lines_changed(tmp_path, "nopad.cfg", drop_pad)
    model = Darknet(parse_cfg_text(cfg.read_text(), str(cfg)), str(cfg))
    save_safetensors(model, tmp_path / "nopad.safetensors")
    frame = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(DarknetError, match=r"nopad\.cfg: \[convolutional\] at line \d+ does not fit a 64x64 input "
                                           r"\(.*Kernel size can't be greater"):
        YoloDetector(cfg, tmp_path / "nopad.safetensors", img_size=64).detect([frame])
    with pytest.raises(DarknetError, match=r"nopad\.cfg: \[route\] at line \d+ does not fit a 320x320 input"):
        YoloDetector(cfg, tmp_path / "nopad.safetensors", img_size=320).detect([frame])
    write_yolo_sample(tmp_path / "data", 0, 3, 2, 4)
    with pytest.raises(DarknetError, match=r"nopad\.cfg: \[convolutional\] at line \d+ does not fit a 64x64"):
        train_detector(tmp_path / "data", tmp_path / "m.safetensors", cfg, init="none", epochs=1, img=64)
    assert not (tmp_path / "m.safetensors").exists()
    # a head with batch_normalize has no bias to hold the objectness prior
    bn_head = tiny_cfg_lines_changed(tmp_path, "bnhead.cfg", lambda lines: lines.insert(
        max(i for i in range(lines.index("[yolo]")) if lines[i] == "[convolutional]") + 1, "batch_normalize=1"))
    with pytest.raises(DarknetError, match=r"bnhead\.cfg: the convolution before the \[yolo\] at line \d+ has "
                                           r"batch_normalize=1"):
        train_detector(tmp_path / "data", tmp_path / "m.safetensors", bn_head, init="none", epochs=1, img=64)
    with pytest.raises(DarknetError, match=r"noyolo\.cfg: no \[yolo\] section"):
        train_detector(tmp_path / "data", tmp_path / "m.safetensors",
                       tiny_cfg_lines_changed(tmp_path, "noyolo.cfg", lambda lines: lines.__delitem__(
                           slice(lines.index("[yolo]"), None))), init="none", epochs=1, img=64)


def test_torch_running_out_of_memory_in_a_layer_is_a_memory_error(monkeypatch):
    # torch's CPU allocator raises a RuntimeError; the CLI says "out of memory" for a MemoryError
    model = load_cfg(TINY)

    def refuse(x):
        raise RuntimeError("[enforce fail at alloc_cpu.cpp:127] DefaultCPUAllocator: can't allocate memory: "
                           "you tried to allocate 1073741824 bytes.")

    monkeypatch.setattr(model.layers[0], "forward", refuse)
    with pytest.raises(MemoryError, match="can't allocate memory"):
        model(torch.zeros(1, 3, 64, 64))


def test_decode_on_hand_made_logits():
    layer = YoloLayer([(10.0, 20.0), (30.0, 40.0)], num_classes=2)
    raw = torch.zeros(1, 2, 2, 2, 7)  # B, A, H, W, 5+C
    raw[0, 1, 1, 0, :4] = torch.tensor([0.0, 0.0, np.log(2.0), 0.0])
    raw[0, 1, 1, 0, 4] = 10.0
    out = layer.decode(raw, img_size=64).view(2, 2, 2, 7)
    # anchor 1, row 1, column 0: centre (0.5 + 0) * 32, (0.5 + 1) * 32, w = 2 * 30, h = 40
    assert out[1, 1, 0, :4].tolist() == pytest.approx([16.0, 48.0, 60.0, 40.0])
    assert out[1, 1, 0, 4] == pytest.approx(1 / (1 + np.exp(-10)))
    assert out[0, 0, 1, :4].tolist() == pytest.approx([48.0, 16.0, 10.0, 20.0])
    assert out[0, 0, 0, 5].item() == pytest.approx(0.5)


def test_nms_and_postprocess_keep_known_boxes():
    boxes = torch.tensor([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 10.0]])
    scores = torch.tensor([0.9, 0.8, 0.7, 0.95])
    assert nms(boxes, scores, 0.5).tolist() == [3, 2]
    assert nms(boxes, scores, 0.99).tolist() == [3, 1, 2]  # 0 is 3's duplicate
    assert box_iou(boxes[:1], boxes[1:2]).item() == pytest.approx(81 / 119)
    # (cx, cy, w, h, obj, class0, class1): two classes on the same spot are not merged
    pred = torch.tensor([[5, 5, 10, 10, 0.9, 0.9, 0.1], [5, 5, 10, 10, 0.9, 0.1, 0.8],
                         [6, 6, 10, 10, 0.8, 0.9, 0.0], [50, 50, 4, 4, 0.1, 0.9, 0.0]])
    out = postprocess(pred, conf=0.25, iou=0.45)
    assert out[:, 5].tolist() == [0, 1] and out[0, :4].tolist() == [0, 0, 10, 10]
    only1 = postprocess(pred, conf=0.25, iou=0.45, class_id=1)
    assert len(only1) == 1 and only1[0, 4].item() == pytest.approx(0.72)


def test_the_shipped_model_sees_other_views_at_the_size_it_learnt():
    from apple_cli.detect.yolo import APPLE_VIEW_FX_PX, APPLE_VIEW_TABLE_M, shipped_input_size

    fx = APPLE_VIEW_FX_PX
    assert shipped_input_size(fx, 640, APPLE_VIEW_TABLE_M) == 320  # the view it was trained on
    assert shipped_input_size(fx, 640, 0.8003) == 320  # a plane fitted a hair further keeps it
    # nearer, the cfg's input holds while the apples look no larger than training's jitter made them
    assert [shipped_input_size(fx, 640, z) for z in (0.7, 0.62, 0.6, 0.5, 0.4, 0.3)] == [320, 320, 256, 224, 160, 160]
    assert shipped_input_size(fx, 848, 0.5) == 320 and shipped_input_size(fx, 640, 0.2, base=128) == 128
    assert [shipped_input_size(fx, 640, z) for z in (0.995, 1.0, 1.005, 1.2, 1.5)] == [416, 416, 416, 480, 608]
    assert [shipped_input_size(f, side, z) for f, side in ((fx, 848), (919.8, 1280), (1379.7, 1920))
            for z in (0.798, 0.802)] == [416] * 6  # the D435's other colour modes at 0.8 m
    assert shipped_input_size(fx, 640, 5.0) == 1280
    # an apple of diameter D on the table: D fx / z image pixels, size / long_side of them in the net
    trained = 0.075 * fx / APPLE_VIEW_TABLE_M * 320 / 640
    for f, side, z in ((fx, 848, 0.8), (919.8, 1280, 0.8), (1379.7, 1920, 0.8), (fx, 848, 1.2), (fx, 640, 1.37),
                       (fx, 640, 0.55), (fx, 640, 0.45)):
        size = shipped_input_size(f, side, z)
        seen = 0.075 * f / z * size / side
        assert size % 32 == 0 and 1 - 13 / size <= seen / trained < 1 + 20 / (size - 20), (f, side, z, size)
    for bad in ((0.0, 640, 0.8), (fx, 640, float("nan")), (fx, -640, 0.8), (fx, 640, float("inf"))):
        with pytest.raises(ValueError):
            shipped_input_size(*bad)


def test_letterbox_maps_back():
    img = np.zeros((480, 640, 3), np.uint8)
    x, lb = letterbox(img, 320)
    assert x.shape == (3, 320, 320) and lb.scale == 0.5 and lb.pad_y == 40
    assert x[:, 0, 0].tolist() == pytest.approx([128 / 255] * 3)  # grey padding
    back = lb.to_image(torch.tensor([[0.0, 40.0, 320.0, 280.0]]))
    assert back.tolist() == [[0.0, 0.0, 640.0, 480.0]]


def test_coco_tiny_finds_a_rendered_apple_as_class_47():
    from apple_cli.synth.scene import apple_boxes, make_scene, render_scene

    spec = make_scene(0, 1, 1, 0)  # one green apple on the table
    r = render_scene(spec, truth=False, depth=False)
    x1, y1, x2, y2 = apple_boxes(r.labels, 1)[0]
    cx, cy, h = (x1 + x2) // 2, (y1 + y2) // 2, int(max(x2 - x1, y2 - y1) * 1.5)
    crop = r.color[cy - h:cy + h, cx - h:cx + h]  # a close-up of it
    det = YoloDetector(*coco_tiny_files(), conf=0.25)
    assert det.class_id == 47 and det.names[47] == "apple"
    boxes = det.detect([crop])[0]
    assert len(boxes) >= 1 and boxes[0, 4] > 0.5
    truth = torch.tensor([[x1 - cx + h, y1 - cy + h, x2 - cx + h, y2 - cy + h]], dtype=torch.float64)
    assert box_iou(torch.from_numpy(boxes[:1, :4]).double(), truth).item() > 0.5


def test_a_cfg_alone_finds_its_weights_or_is_refused(tmp_path):
    from apple_cli.cli import cli
    from apple_cli.detect.yolo import weights_for_cfg
    from apple_cli.synth.scene import make_scene, render_scene

    # the COCO tiny cfg, by content wherever it lies, stands for the installed COCO weights
    copy = tmp_path / "tiny.cfg"
    copy.write_bytes(TINY.read_bytes())
    assert weights_for_cfg(copy) == coco_tiny_files()[1]
    frame = render_scene(make_scene(0, 1, 3, 0), truth=False, depth=False).color
    alone = YoloDetector(copy, None, img_size=608, conf=0.05).detect([frame])[0]
    named = YoloDetector(*coco_tiny_files(), img_size=608, conf=0.05).detect([frame])[0]
    assert len(named) >= 1 and np.array_equal(alone, named)
    # any other cfg alone used to run the random start: hundreds of boxes all scored about 0.25
    random_start = YoloDetector(FULL, None, img_size=320, random_weights=True).detect([frame])[0]
    assert len(random_start) > 50 and np.all(np.abs(random_start[:, 4] - 0.25) < 0.02)
    with pytest.raises(DarknetError, match=r"yolov3\.cfg: give its weights too \(--weights\)"):
        YoloDetector(FULL, None)
    r = CliRunner().invoke(cli, ["evaluate-detector", str(tmp_path), "--cfg", str(FULL)])
    assert r.exit_code == 1 and r.output.startswith("Error: ") and "give its weights too" in r.output
    r = CliRunner().invoke(cli, ["evaluate-detector", str(tmp_path), "--img", "100"])
    assert r.exit_code == 2 and "multiple of 32" in r.output


def quarter_tiny_cfg(folder):
    """yolov3-tiny at a quarter of its width (every filters= line but the heads' divided by 4):
    quick to train."""
    def quarter(lines):
        lines[:] = [f"filters={int(line.split('=')[1]) // 4}" if line.startswith("filters=") and line != "filters=255"
                    else line for line in lines]

    return tiny_cfg_lines_changed(folder, "quarter.cfg", quarter)


def test_resume_refuses_a_spoilt_checkpoint_and_says_when_there_is_none(tmp_path):
    from safetensors import safe_open
    from safetensors.torch import save_file

    from apple_cli.detect.train import TrainError, train_detector
    from apple_cli.synth.scene import write_yolo_sample

    write_yolo_sample(tmp_path / "data", 0, 3, 2, 4)
    cfg, model = quarter_tiny_cfg(tmp_path), tmp_path / "m.safetensors"
    said = []
    train_detector(tmp_path / "data", model, cfg, init="none", epochs=1, img=64, batch=1, resume=True, log=said.append)
    ckpt = tmp_path / "m.safetensors.ckpt.safetensors"
    assert said[0] == f"no checkpoint {ckpt} to resume from: training from epoch 1" and ckpt.is_file()
    whole, trained = ckpt.read_bytes(), model.read_bytes()
    with safe_open(str(ckpt), "pt") as fh:
        meta, tensors = fh.metadata(), {k: fh.get_tensor(k).clone() for k in fh.keys()}  # not views of the file
    first_model_tensor = sorted(k for k in tensors if k.startswith("model."))[0]
    spoilt = {"cut short": lambda: ckpt.write_bytes(whole[:len(whole) // 2]),
              "no epoch": lambda: save_file(tensors, ckpt, {k: v for k, v in meta.items() if k != "epoch"}),
              "a tensor missing": lambda: save_file({k: v for k, v in tensors.items() if k != first_model_tensor},
                                                    ckpt, meta)}
    for what, spoil in spoilt.items():
        spoil()
        with pytest.raises(TrainError, match=r"m\.safetensors\.ckpt\.safetensors: not a (readable checkpoint|"
                                             r"checkpoint of this training).*; delete it or drop --resume"):
            train_detector(tmp_path / "data", model, cfg, init="none", epochs=2, img=64, batch=1, resume=True)
        assert model.read_bytes() == trained, what


def test_a_few_training_steps_lower_the_loss(tmp_path):
    from apple_cli.detect.train import load_dataset, train_detector
    from apple_cli.synth.scene import write_yolo_sample

    for i in range(4):
        write_yolo_sample(tmp_path / "data", i, 3, 2, 4)
    assert len(load_dataset(tmp_path / "data")) == 4
    cfg = quarter_tiny_cfg(tmp_path)
    rec = train_detector(tmp_path / "data", tmp_path / "m.safetensors", cfg, init="none", epochs=6, img=128,
                         batch=1, seed=1, lr=3e-3)
    losses = [h["loss"] for h in rec["history"]]
    assert losses[-1] < 0.9 * losses[0] and losses == sorted(losses, reverse=True), losses
    assert (tmp_path / "m.cfg").is_file() and (tmp_path / "m.names").read_text() == "apple\n"
    # resume: the checkpoint continues to more epochs; the same seed gives the same model
    again = train_detector(tmp_path / "data", tmp_path / "n.safetensors", cfg, init="none", epochs=3, img=128,
                           batch=1, seed=1, lr=3e-3)
    first_three = (tmp_path / "n.safetensors").read_bytes()
    twin = train_detector(tmp_path / "data", tmp_path / "t.safetensors", cfg, init="none", epochs=3, img=128,
                          batch=1, seed=1, lr=3e-3)
    assert twin["history"] == again["history"]
    assert (tmp_path / "t.safetensors").read_bytes() == first_three
    more = train_detector(tmp_path / "data", tmp_path / "n.safetensors", cfg, init="none", epochs=6, img=128,
                          batch=1, seed=1, lr=3e-3, resume=True)
    assert len(more["history"]) == 6 and more["history"][:3] == again["history"]
    det = YoloDetector(tmp_path / "m.cfg", tmp_path / "m.safetensors")
    assert det.class_id == 0 and det.img_size == 128


def test_train_detector_cli_rejects_bad_size(tmp_path):
    r = CliRunner().invoke(__import__("apple_cli.cli", fromlist=["cli"]).cli,
                           ["train-detector", str(tmp_path), "-o", str(tmp_path / "m.safetensors"), "--img", "100"])
    assert r.exit_code == 2


def test_shipped_apple_model_beats_coco_on_unseen_synth(tmp_path):
    from apple_cli.detect.train import evaluate_detector, load_dataset
    from apple_cli.synth.scene import write_yolo_sample

    for i in range(8):
        write_yolo_sample(tmp_path, i, 2000, 3, 6)  # the model card's held-out seed
    data = load_dataset(tmp_path)
    apple = evaluate_detector(YoloDetector(), data)
    coco = evaluate_detector(YoloDetector(*coco_tiny_files(), img_size=416), data)
    assert apple["recall"] >= 0.95 and apple["ap50"] >= 0.95
    assert apple["ap50"] > coco["ap50"] + 0.5


def test_detector_scores_on_images_without_apples():
    # rates over nothing are undefined (None), not 0; a box where no apple is counts false
    from apple_cli.detect.train import Sample, evaluate_detector

    class Stub:
        conf = 0.25

        def __init__(self, found):
            self.found = np.array(found, dtype=np.float32).reshape(-1, 5)

        def detect(self, images):
            return [self.found for _ in images]

    empty = [Sample(np.zeros((64, 64, 3), np.uint8), np.zeros((0, 4)))]
    quiet = evaluate_detector(Stub([]), empty)
    assert (quiet["ap50"], quiet["recall"], quiet["precision"], quiet["apples"]) == (None, None, None, 0)
    wrong = evaluate_detector(Stub([[1, 1, 20, 20, 0.9]]), empty)
    assert (wrong["ap50"], wrong["recall"], wrong["precision"]) == (None, None, 0.0)
    one = [Sample(np.zeros((64, 64, 3), np.uint8), np.array([[1.0, 1.0, 20.0, 20.0]]))]
    hit = evaluate_detector(Stub([[1, 1, 20, 20, 0.9]]), one)
    assert (hit["ap50"], hit["recall"], hit["precision"]) == (1.0, 1.0, 1.0)
    missed = evaluate_detector(Stub([]), one)
    assert (missed["ap50"], missed["recall"], missed["precision"]) == (0.0, 0.0, None)


def test_real_orchard_photo_as_in_the_model_card():
    from apple_cli.detect.train import evaluate_on_photo
    from conftest import real

    photo = real("ecopom_fuji_orchard_1_0m_P1.png")
    ours = evaluate_on_photo(YoloDetector(img_size=832), photo)
    assert ours["apples"] == 7 and ours["distractors"] == 4
    assert (ours["apples_found"], ours["distractors_called_apple"]) == (3, 1)
    coco = evaluate_on_photo(YoloDetector(*coco_tiny_files(), img_size=1024), photo)
    assert (coco["apples_found"], coco["distractors_called_apple"]) == (4, 0)
    coco = evaluate_on_photo(YoloDetector(*coco_tiny_files(), img_size=1280), photo)
    assert (coco["apples_found"], coco["distractors_called_apple"]) == (6, 1)
    # detect keeps all 6 of those apples and drops the tennis ball and the boxes on parts of
    # apples (before, its masks by saturation, made for a belt, kept no box among the leaves;
    # GrabCut alone, without the second try beside other boxes, kept 4)
    assert (coco["apples_kept"], coco["distractors_kept"], coco["detections"], coco["detections_kept"]) == (6, 0, 18, 7)


def test_training_reads_synth_recordings(tmp_path):
    from apple_cli.detect.train import load_dataset
    from apple_cli.synth import write_scene

    summary = write_scene(tmp_path, 0, 5, 2, 3, 1, "bag")
    (sample,) = load_dataset(tmp_path)
    want = [a["box"] for a in summary["apples"] if a["box"] and a["visible_pixels"] >= 30]
    assert sample.boxes.tolist() == want and sample.rgb().shape == (480, 640, 3)


def test_weights_of_another_model_are_refused_by_what_differs(tmp_path):
    # the shipped apple weights with the COCO cfgs: yolov3's layers are others, yolov3-tiny's
    # last convolutions have 255 outputs (80 classes) where the file's have 18 (one)
    from apple_cli.cli import cli
    from apple_cli.detect.yolo import APPLE_WEIGHTS, load_model

    with pytest.raises(DarknetError, match=r"apple-yolov3-tiny\.safetensors: tensors do not match .*yolov3\.cfg "
                                           r"\(first difference: layers\.1\.bn\.bias, missing from the file"):
        load_model(FULL, APPLE_WEIGHTS)
    with pytest.raises(DarknetError, match=r"layers\.15\.conv\.weight is \(18, 512, 1, 1\) in the file, "
                                           r"\(255, 512, 1, 1\) for the cfg: the weights of another cfg or "
                                           r"class count"):
        load_model(TINY, APPLE_WEIGHTS)
    # weights alone do not say the network: a usage error, before anything is read
    res = CliRunner().invoke(cli, ["detect", str(tmp_path), "-o", str(tmp_path / "o"), "--weights", str(APPLE_WEIGHTS)])
    assert res.exit_code == 2 and "--weights needs --cfg" in res.output
    res = CliRunner().invoke(cli, ["evaluate-detector", str(tmp_path), "--weights", str(APPLE_WEIGHTS)])
    assert res.exit_code == 2 and "--weights needs --cfg" in res.output
    with pytest.raises(DarknetError, match=r"^--class-id 5: the model has 1 class$"):
        YoloDetector(class_id=5)


def test_training_from_coco_copies_all_but_the_heads_and_keeps_the_frozen_backbone(tmp_path):
    # the default start (--init coco-tiny) had no test: every COCO yolov3-tiny tensor but the two
    # class heads' convolutions is copied, the first 9 blocks (weights and BN statistics) stay
    # COCO's through training while the heads learn; --init FILE starts from a trained model,
    # and a .weights output is Darknet's file of the same tensors
    from apple_cli.detect.darknet import read_darknet_weights
    from apple_cli.detect.train import train_detector
    from apple_cli.detect.yolo import coco_tiny_files, load_model
    from apple_cli.synth.scene import write_yolo_sample

    coco = load_cfg(coco_tiny_files()[0])
    read_darknet_weights(coco, coco_tiny_files()[1])
    coco_state = coco.state_dict()
    heads = {k for k in coco_state if k.startswith(tuple(f"layers.{i - 1}.conv." for i in coco.yolo_index))}
    assert len(heads) == 4  # two heads, a weight and a bias each
    for i in range(2):
        write_yolo_sample(tmp_path / "data", i, 3, 2, 4)
    rec = train_detector(tmp_path / "data", tmp_path / "m.safetensors", epochs=1, img=64, batch=1)
    assert rec["init"] == "coco-tiny" and rec["tensors_initialised"] == len(coco_state) - len(heads)
    trained = load_model(tmp_path / "m.cfg", tmp_path / "m.safetensors").state_dict()

    def as_saved(v):  # the .safetensors holds half floats, as the shipped model does
        return v.half().to(v.dtype) if v.is_floating_point() else v

    frozen = [k for k in coco_state if int(k.split(".")[1]) < 9]
    assert frozen and all(torch.equal(trained[k], as_saved(coco_state[k])) for k in frozen)
    assert any(not torch.equal(trained[k], as_saved(coco_state[k])) for k in coco_state
               if int(k.split(".")[1]) >= 9 and k not in heads)
    assert all(trained[k].shape[0] == 18 for k in heads)  # 3 anchors x (5 + 1 class)
    # from a model file: every tensor taken from it, nothing frozen by default; to Darknet's format
    again = train_detector(tmp_path / "data", tmp_path / "n.weights", init=str(tmp_path / "m.safetensors"),
                           epochs=1, img=64, batch=1)
    assert again["tensors_initialised"] == len(trained)
    darknet = load_model(tmp_path / "n.cfg", tmp_path / "n.weights").state_dict()
    assert set(darknet) == set(trained) and any(not torch.equal(darknet[k], trained[k]) for k in frozen)
