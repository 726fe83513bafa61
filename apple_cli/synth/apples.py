"""Apple shapes: spheroids with stem and calyx cavities (and calyx lobes), as meshes and as
dense area-uniform samples for ground-truth curvature."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AppleShape:
    """An apple in its own frame (z = stem axis, stem end at +z), metres.

    Attributes:
        a: equatorial semi-axis (diameter / 2).
        c: polar semi-axis (height / 2).
        stem_depth, stem_width: stem cavity depth (m) and angular width (rad).
        calyx_depth, calyx_width: same for the calyx end.
        lobes: relative depth modulation of the calyx by five lobes (0..1).
    """

    a: float
    c: float
    stem_depth: float
    stem_width: float
    calyx_depth: float
    calyx_width: float
    lobes: float

    def surface(self, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Points of the surface.

        Args:
            theta: polar angles from the stem axis (rad).
            phi: azimuths (rad), shaped as ``theta``.

        Returns:
            (..., 3) points in the apple's frame (m).
        """
        st, ct = np.sin(theta), np.cos(theta)
        base = np.stack([self.a * st * np.cos(phi), self.a * st * np.sin(phi), self.c * ct], axis=-1)
        r = np.linalg.norm(base, axis=-1)
        dip = self.stem_depth * np.exp(-(theta / self.stem_width) ** 2) + self.calyx_depth * (
            1 + self.lobes * np.cos(5 * phi)) * np.exp(-((np.pi - theta) / self.calyx_width) ** 2)
        return base * ((r - dip) / r)[..., None]

    def mesh(self, n_theta: int = 96, n_phi: int = 192):
        """A triangle mesh of the surface (what the renderer ray-casts).

        Args:
            n_theta, n_phi: rings and points per ring.

        Returns:
            ``(vertices (V, 3), triangles (T, 3) int32)`` with outward winding.
        """
        theta = np.linspace(0, np.pi, n_theta + 1)[1:-1]
        phi = np.linspace(0, 2 * np.pi, n_phi, endpoint=False)
        tt, pp = np.meshgrid(theta, phi, indexing="ij")
        ring = self.surface(tt, pp).reshape(-1, 3)
        top = self.surface(np.array([0.0]), np.array([0.0]))
        bottom = self.surface(np.array([np.pi]), np.array([0.0]))
        verts = np.concatenate([top, ring, bottom])
        tris = []
        nr = len(theta)
        idx = lambda i, j: 1 + i * n_phi + (j % n_phi)
        for j in range(n_phi):
            tris.append((0, idx(0, j), idx(0, j + 1)))
            tris.append((len(verts) - 1, idx(nr - 1, j + 1), idx(nr - 1, j)))
        i = np.arange(nr - 1)[:, None]
        j = np.arange(n_phi)[None, :]
        a, b = idx(i, j), idx(i + 1, j)
        c, d = idx(i + 1, j + 1), idx(i, j + 1)
        quads = np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], axis=2).reshape(-1, 3)
        tris = np.concatenate([np.array(tris), quads]).astype(np.int32)
        return verts, tris

    def samples(self, n: int = 30000) -> np.ndarray:
        """About area-uniform points (Fibonacci directions mapped onto the surface), where the
        truth's local spheres are fitted.

        Args:
            n: how many.

        Returns:
            (n, 3) points in the apple's frame (m).
        """
        k = np.arange(n) + 0.5
        theta = np.arccos(1 - 2 * k / n)
        phi = np.pi * (1 + 5 ** 0.5) * k
        return self.surface(theta, phi % (2 * np.pi))


def albedo(local: np.ndarray, shape: AppleShape, palette: np.ndarray, streak: float, blush: float, seed: int) -> np.ndarray:
    """Skin colour: a ground colour, a blush with streaks, and a darker cavity.

    Args:
        local: (N, 3) points in the apple's frame (m).
        shape: the apple.
        palette: the cultivar's ground and blush colours, (2, 3) RGB in [0, 1].
        streak: how strong the streaks are where the blush fades (0..1).
        blush: the blush's weight over the ground colour before its waves (0..1).
        seed: the streak pattern's seed.

    Returns:
        (N, 3) RGB in [0, 1].
    """
    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 2 * np.pi, 3)
    u = local / np.linalg.norm(local, axis=1, keepdims=True)
    phi = np.arctan2(u[:, 1], u[:, 0])
    theta = np.arccos(np.clip(u[:, 2], -1, 1))
    # the blush: a smooth field of three low-frequency waves over the skin
    dirs = rng.normal(size=(3, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    field = np.sin(np.pi * rng.uniform(0.8, 1.6, 3) * (u @ dirs.T) + rng.uniform(0, 2 * np.pi, 3)).mean(1)
    w = np.clip(blush + 0.6 * field, 0, 1)
    # fine streaks along the meridians, strongest where the blush fades into the ground colour
    fine = 0.5 * np.sin(41 * phi + 0.8 * np.sin(3 * theta + ph[1])) + 0.5 * np.sin(67 * phi + ph[2])
    w = np.clip(w + 1.5 * streak * fine * 4 * w * (1 - w), 0, 1)
    ground, over = palette[0], palette[1]
    w = w[:, None]
    col = ground * (1 - w) + over * w
    cavity = np.exp(-(theta / (shape.stem_width * 0.8)) ** 2) + np.exp(-((np.pi - theta) / (shape.calyx_width * 0.8)) ** 2)
    col = col * (1 - 0.45 * np.clip(cavity, 0, 1))[:, None] + np.array([0.25, 0.2, 0.08]) * 0.45 * np.clip(cavity, 0, 1)[:, None]
    return np.clip(col, 0, 1)


PALETTES = {
    "red": np.array([[0.75, 0.7, 0.25], [0.62, 0.06, 0.07]]),
    "yellow": np.array([[0.9, 0.78, 0.25], [0.85, 0.45, 0.15]]),
    "green": np.array([[0.45, 0.7, 0.2], [0.6, 0.72, 0.22]]),
}
