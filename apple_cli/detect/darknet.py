"""Darknet ``.cfg`` networks in PyTorch and the ``.weights`` format, read and written.

The network is built block by block from the cfg ([convolutional], [maxpool], [upsample],
[route], [shortcut], [yolo]); the forward pass keeps every block's output so route and
shortcut blocks can reach back. ``.weights`` files are raw float32 arrays after a small
header, in cfg order; their size is checked against the cfg before anything is allocated.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from apple_cli.errors import AppleSuctionError, one_line

SUPPORTED = {"net", "network", "convolutional", "maxpool", "upsample", "route", "shortcut", "yolo"}
MAX_CFG_BYTES = 1 << 20


class DarknetError(AppleSuctionError):
    """A cfg or weights file that does not describe a network we can build."""


@dataclass
class Block:
    """One ``[section]`` of a cfg with its ``key=value`` options (strings).

    Attributes:
        kind: the section's name (``net``, ``convolutional``, ``yolo``...).
        options: its ``key=value`` lines, as text.
        line: where it starts in the cfg (from 1), for messages.
    """

    kind: str
    options: dict[str, str] = field(default_factory=dict)
    line: int = 0

    def int(self, key: str, default: int | None = None) -> int:
        """An option as an integer.

        Args:
            key: the option's name.
            default: what a block without it gives (None: it is required).

        Returns:
            The value.

        Raises:
            DarknetError: a required option missing, or a value that is not a number.
            ValueError: a number that is not a whole one (the builder names the block).
        """
        return int(self._get(key, default))

    def float(self, key: str, default: float | None = None) -> float:
        """An option as a float.

        Args:
            key, default: as :meth:`int`.

        Returns:
            The value.

        Raises:
            DarknetError: a required option missing, or a value that is not a number.
        """
        return float(self._get(key, default))

    def ints(self, key: str, default: str | None = None) -> list[int]:
        """An option as a comma-separated list of integers (``anchors``, ``mask``, ``layers``).

        Args:
            key: the option's name.
            default: the list's text for a block without it (None: it is required).

        Returns:
            The integers (empty items skipped).

        Raises:
            DarknetError: a required option missing, or a first item that is not a number.
            ValueError: an item that is not a whole number (the builder names the block).
        """
        text = str(self._get(key, default))
        return [int(x) for x in text.split(",") if x.strip()]

    def _get(self, key, default):
        if key in self.options:
            value = self.options[key]
        elif default is not None:
            return default
        else:
            raise DarknetError(f"[{self.kind}] at line {self.line}: missing {key}=")
        try:
            float(value.split(",")[0])
        except ValueError:
            raise DarknetError(f"[{self.kind}] at line {self.line}: {key}={value!r} is not a number") from None
        return value


def read_cfg_text(path: str | os.PathLike) -> str:
    """The text of a Darknet cfg (a UTF-8 byte-order mark, as Windows editors save, skipped).

    Args:
        path: the ``.cfg``.

    Returns:
        Its text.

    Raises:
        DarknetError: unreadable, not UTF-8, or too large for a cfg.
    """
    p = Path(path)
    try:
        if p.stat().st_size > MAX_CFG_BYTES:
            raise DarknetError(f"{p}: {p.stat().st_size} bytes is too large for a cfg")
        return p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise DarknetError(f"{p}: cannot read cfg ({exc.__class__.__name__}: {exc})") from None


def parse_cfg(path: str | os.PathLike) -> list[Block]:
    """Parse a Darknet cfg into blocks (comments and blank lines dropped).

    Args:
        path: the ``.cfg``.

    Returns:
        The :class:`Block` s in file order, ``[net]`` first.

    Raises:
        DarknetError: unreadable, too large, a line outside a section, an unknown section, or
            no [net] block first.
    """
    return parse_cfg_text(read_cfg_text(path), str(path))


def parse_cfg_text(text: str, name: str = "cfg") -> list[Block]:
    """:func:`parse_cfg` on a string.

    Args:
        text: the cfg's contents.
        name: what to call it in messages (its path).

    Returns:
        The blocks in order, ``[net]`` first.

    Raises:
        DarknetError: a line that is neither ``[section]`` nor ``key=value``, a section this
            port does not build, or a first section other than ``[net]``.
    """
    blocks: list[Block] = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].split(";", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"\[([a-z_]+)\]", line)
        if m:
            if m.group(1) not in SUPPORTED:
                raise DarknetError(f"{name}: line {n}: unsupported section [{m.group(1)}]")
            blocks.append(Block(m.group(1), {}, n))
        elif "=" in line and blocks:
            key, value = line.split("=", 1)
            blocks[-1].options[key.strip()] = value.strip()
        else:
            raise DarknetError(f"{name}: line {n}: expected [section] or key=value, got {line[:40]!r}")
    if not blocks or blocks[0].kind not in ("net", "network"):
        raise DarknetError(f"{name}: the first section must be [net]")
    return blocks


class YoloLayer(nn.Module):
    """Decodes one detection head: sigmoid xy + grid, exp wh x anchors (net-input pixels),
    sigmoid objectness and classes.

    Args:
        anchors: the head's anchors, ``(w, h)`` in net-input pixels.
        num_classes: classes the head predicts.
    """

    def __init__(self, anchors: list[tuple[float, float]], num_classes: int):
        super().__init__()
        self.register_buffer("anchors", torch.tensor(anchors, dtype=torch.float32), persistent=False)
        self.num_classes = num_classes

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reshape a head's output per anchor.

        Args:
            x: (B, A*(5+C), H, W) raw head output.

        Returns:
            (B, A, H, W, 5+C) raw logits.
        """
        b, _, h, w = x.shape
        return x.view(b, len(self.anchors), self.num_classes + 5, h, w).permute(0, 1, 3, 4, 2).contiguous()

    def decode(self, raw: torch.Tensor, img_size: int) -> torch.Tensor:
        """Boxes and scores of a head's logits.

        Args:
            raw: (B, A, H, W, 5+C) logits (:meth:`forward`).
            img_size: the network input (pixels), which sets the head's stride.

        Returns:
            (B, A*H*W, 5+C): cx, cy, w, h (network-input pixels), objectness and class
            probabilities.
        """
        b, a, h, w, _ = raw.shape
        stride = img_size / w
        gy, gx = torch.meshgrid(torch.arange(h, dtype=raw.dtype), torch.arange(w, dtype=raw.dtype), indexing="ij")
        xy = (raw[..., :2].sigmoid() + torch.stack([gx, gy], -1)) * stride
        wh = raw[..., 2:4].exp().clamp(max=1e4) * self.anchors.view(1, a, 1, 1, 2)
        rest = raw[..., 4:].sigmoid()
        return torch.cat([xy, wh, rest], -1).view(b, -1, 5 + self.num_classes)


class _Pad(nn.Module):
    """Darknet's maxpool padding (size - 1 in all, more on the right/bottom), replicating edges
    so the padding never wins the max (Darknet skips out-of-image cells)."""

    def __init__(self, total: int):
        super().__init__()
        self.pad = (total // 2, total - total // 2, total // 2, total - total // 2)

    def forward(self, x):
        """``x`` padded by repeating its edges (the extra cell of an odd total on the right and
        bottom)."""
        return nn.functional.pad(x, self.pad, mode="replicate") if any(self.pad) else x


class Darknet(nn.Module):
    """A network built from cfg blocks.

    Args:
        blocks: the cfg's blocks (:func:`parse_cfg`), ``[net]`` first.
        name: the cfg's name, for messages.

    Attributes:
        net: the [net] options; ``width``/``height`` the input size.
        yolo_layers: the detection heads in cfg order.
        num_classes: classes of the heads.
    """

    def __init__(self, blocks: list[Block], name: str = "cfg"):
        super().__init__()
        self.blocks = blocks[1:]
        self.net = blocks[0]
        self.name = name
        self.layers = nn.ModuleList()
        self.yolo_index: list[int] = []
        self.sources: dict[int, list[int]] = {}  # route/shortcut block -> the blocks it reads
        try:  # a block's own errors ("[kind] at line N: ...") do not know the file's name
            self.width = self.net.int("width", 416)
            self.height = self.net.int("height", 416)
            channels: list[int] = []
            in_ch = self.net.int("channels", 3)
            for i, blk in enumerate(self.blocks):
                try:
                    module, out_ch = self._make(blk, i, in_ch, channels)
                except (ValueError, IndexError) as exc:
                    raise DarknetError(f"[{blk.kind}] at line {blk.line}: {exc}") from None
                self.layers.append(module)
                channels.append(out_ch)
                in_ch = out_ch
        except DarknetError as exc:
            raise DarknetError(f"{name}: {exc}") from None
        if not self.yolo_index:
            raise DarknetError(f"{name}: no [yolo] section")
        classes = {self.layers[i].num_classes for i in self.yolo_index}
        if len(classes) != 1:
            raise DarknetError(f"{name}: [yolo] sections disagree on classes")
        self.num_classes = classes.pop()

    def _make(self, blk: Block, i: int, in_ch: int, channels: list[int]):
        if blk.kind == "convolutional":
            bn = blk.int("batch_normalize", 0)
            filters, size, stride = blk.int("filters"), blk.int("size"), blk.int("stride", 1)
            pad = size // 2 if blk.int("pad", 0) else blk.int("padding", 0)
            if filters <= 0 or size <= 0 or stride <= 0:
                raise ValueError("filters, size and stride must be positive")
            seq = nn.Sequential()
            seq.add_module("conv", nn.Conv2d(in_ch, filters, size, stride, pad, bias=not bn))
            if bn:
                seq.add_module("bn", nn.BatchNorm2d(filters, momentum=0.01, eps=1e-5))
            act = blk.options.get("activation", "linear")
            if act == "leaky":
                seq.add_module("leaky", nn.LeakyReLU(0.1))
            elif act != "linear":
                raise ValueError(f"unsupported activation {act!r}")
            return seq, filters
        if blk.kind == "maxpool":
            size, stride = blk.int("size"), blk.int("stride", 1)
            total = blk.int("padding", size - 1)
            return nn.Sequential(_Pad(total), nn.MaxPool2d(size, stride)), in_ch
        if blk.kind == "upsample":
            return nn.Upsample(scale_factor=blk.int("stride", 2), mode="nearest"), in_ch
        if blk.kind == "route":
            idx = [x if x >= 0 else i + x for x in blk.ints("layers")]
            if any(not 0 <= x < i for x in idx):
                raise ValueError(f"layers={blk.options['layers']} points outside 0..{i - 1}")
            self.sources[i] = idx
            return nn.Identity(), sum(channels[x] for x in idx)
        if blk.kind == "shortcut":
            src = blk.int("from")
            src = src if src >= 0 else i + src
            if not 0 <= src < i or channels[src] != in_ch:
                raise ValueError(f"from={blk.options['from']} does not match the previous layer's channels")
            self.sources[i] = [src]
            return nn.Identity(), in_ch
        if blk.kind == "yolo":
            mask = blk.ints("mask")
            a = blk.ints("anchors")
            pairs = [(float(a[k]), float(a[k + 1])) for k in range(0, len(a) - 1, 2)]
            if any(not 0 <= m < len(pairs) for m in mask):
                raise ValueError("mask names an anchor that is not there")
            classes = blk.int("classes")
            if in_ch != len(mask) * (classes + 5):
                raise ValueError(f"the layer before has {in_ch} filters, expected {len(mask) * (classes + 5)}")
            self.yolo_index.append(i)
            layer = YoloLayer([pairs[m] for m in mask], classes)
            layer.ignore_thresh = blk.float("ignore_thresh", 0.7)
            return layer, in_ch
        raise ValueError(f"unsupported section [{blk.kind}]")

    @property
    def yolo_layers(self) -> list[YoloLayer]:
        """The detection heads, in cfg order."""
        return [self.layers[i] for i in self.yolo_index]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Run the network, caching the outputs that route and shortcut layers take.

        Args:
            x: (B, 3, S, S) images in [0, 1], S a multiple of 32.

        Returns:
            Each head's raw logits (B, A, H, W, 5+C), in cfg order.

        Raises:
            DarknetError: a layer that cannot take what reaches it at this input size (a kernel
                larger than what is left of the image, a route joining maps of different sizes).
            MemoryError: torch could not allocate a layer's output.
        """
        cache: list[torch.Tensor] = []
        heads = []
        size = f"{x.shape[-1]}x{x.shape[-2]}"
        for i, (blk, layer) in enumerate(zip(self.blocks, self.layers)):
            try:
                if blk.kind == "route":
                    x = torch.cat([cache[k] for k in self.sources[i]], 1)
                elif blk.kind == "shortcut":
                    x = x + cache[self.sources[i][0]]
                elif blk.kind == "yolo":
                    heads.append(layer(x))
                else:
                    x = layer(x)
            except RuntimeError as exc:  # torch's shape errors and CPU allocation failures
                said = one_line(exc)
                if isinstance(exc, torch.OutOfMemoryError) or "allocate" in said:
                    raise MemoryError(said) from None
                raise DarknetError(f"{self.name}: [{blk.kind}] at line {blk.line} does not fit a {size} input "
                                   f"({said})") from None
            cache.append(x)
        return heads

    def detections(self, x: torch.Tensor) -> torch.Tensor:
        """Decoded predictions of all heads.

        Args:
            x: as :meth:`forward`.

        Returns:
            (B, N, 5+C), as :meth:`YoloLayer.decode` gives them, the heads one after another.
        """
        size = x.shape[-1]
        return torch.cat([yl.decode(h, size) for yl, h in zip(self.yolo_layers, self.forward(x))], 1)

    def conv_units(self):
        """(conv, bn or None) in cfg order: the units stored in a .weights file."""
        for blk, layer in zip(self.blocks, self.layers):
            if blk.kind == "convolutional":
                yield layer.conv, getattr(layer, "bn", None)

    def weights_count(self) -> int:
        """Floats a matching .weights file holds (= the parameter count of the convolutions)."""
        n = 0
        for conv, bn in self.conv_units():
            n += conv.weight.numel() + (4 * bn.num_features if bn is not None else conv.bias.numel())
        return n


def load_cfg(path: str | os.PathLike) -> Darknet:
    """Build the network of a cfg file (random weights).

    Args:
        path: the Darknet ``.cfg``.

    Returns:
        :class:`Darknet`, its layers as the cfg lists them.

    Raises:
        DarknetError: as :func:`parse_cfg`, a section the network cannot build (a missing or
            bad setting, a route to a layer that does not exist), no [yolo] section, or [yolo]
            sections that disagree on the classes.
    """
    return Darknet(parse_cfg(path), str(path))


HEADER_MAX = 20


def read_darknet_weights(model: Darknet, path: str | os.PathLike) -> dict:
    """Load a Darknet ``.weights`` file into ``model``.

    Header: major, minor, revision (int32), then ``seen`` (uint64 when major*10+minor >= 2,
    else uint32); then per convolution in cfg order: BN bias, scale, running mean, running var,
    conv weights; or conv bias, conv weights without BN.

    Args:
        model: the network of the file's cfg (:func:`load_cfg`); its parameters are replaced.
        path: the ``.weights`` file.

    Returns:
        The header: ``{"major", "minor", "revision", "seen"}``.

    Raises:
        DarknetError: unreadable, or a float count that differs from the cfg's (both named).
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            raw = fh.read(12)
            if len(raw) != 12:
                raise DarknetError(f"{p}: too short for a Darknet weights header")
            head = np.frombuffer(raw, dtype="<i4")
            major, minor, revision = (int(v) for v in head)
            wide = major * 10 + minor >= 2 and major < 1000 and minor < 1000
            seen_raw = fh.read(8 if wide else 4)
            if len(seen_raw) != (8 if wide else 4):
                raise DarknetError(f"{p}: too short for a Darknet weights header")
            seen = int(np.frombuffer(seen_raw, dtype="<u8" if wide else "<u4")[0])
            header_bytes = 12 + len(seen_raw)
            size = os.fstat(fh.fileno()).st_size
            expected = model.weights_count()
            have, spare = divmod(size - header_bytes, 4)
            if (have, spare) != (expected, 0):
                # a part of a float is counted too: rounded away, it read "holds N floats ... needs N"
                held = f"{have:,} floats" + (f" and {spare} byte(s)" if spare else "")
                why = "cut short" if have < expected else "longer than its weights"
                raise DarknetError(f"{p}: holds {held} after its header but {model.name} needs {expected:,} "
                                   f"floats: {why}, or the weights of another cfg")
            data = np.frombuffer(fh.read(), dtype="<f4")
    except OSError as exc:
        raise DarknetError(f"{p}: cannot read weights ({exc.strerror or exc})") from None
    pos = 0

    def take(t: torch.Tensor):
        nonlocal pos
        n = t.numel()
        with torch.no_grad():
            t.copy_(torch.from_numpy(data[pos:pos + n].copy()).view_as(t))
        pos += n

    for conv, bn in model.conv_units():
        if bn is not None:
            for t in (bn.bias, bn.weight, bn.running_mean, bn.running_var):
                take(t)
        else:
            take(conv.bias)
        take(conv.weight)
    return {"major": major, "minor": minor, "revision": revision, "seen": seen}


def write_darknet_weights(model: Darknet, path: str | os.PathLike, seen: int = 0,
                          version: tuple[int, int, int] = (0, 2, 0)) -> None:
    """Write ``model`` as a Darknet ``.weights`` file (atomically): the inverse of
    :func:`read_darknet_weights`, bit-exact.

    Args:
        model: the network (its convolutions in cfg order, batch-norm parameters first).
        path: the file to write.
        seen: the images-seen count of the header.
        version: the header's (major, minor, revision); 0.2 and later store ``seen`` in 64 bits.
    """
    from apple_cli.fileio import atomic_output

    major, minor, revision = version
    wide = major * 10 + minor >= 2
    with atomic_output(path, "wb") as fh:
        fh.write(np.array(version, dtype="<i4").tobytes())
        fh.write(np.array([seen], dtype="<u8" if wide else "<u4").tobytes())
        for conv, bn in model.conv_units():
            parts = [bn.bias, bn.weight, bn.running_mean, bn.running_var] if bn is not None else [conv.bias]
            for t in parts + [conv.weight]:
                fh.write(t.detach().to(torch.float32).contiguous().numpy().astype("<f4").tobytes())
