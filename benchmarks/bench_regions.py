"""Speed of suction labelling on a 4,000-point apple-like cloud, as ratios against baselines
run in the same process: Open3D's estimate_normals (radius 15 mm), a per-point numpy lstsq
loop of the paper's fit (the target's baseline) and, for reference, a per-point loop of the
default's own tangent-frame fit.

    .venv/bin/python benchmarks/bench_regions.py
"""

import time

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from apple_cli.batch import keep_heap_warm
from apple_cli.regions import (ANCHOR_SPACING, PRESELECT, anchor_subset, fit_patch, label_cloud, label_from_curvature,
                                local_quadric_fits, margins_for_noise, smoothed_curvature)


def apple_cloud(n=4000, R=0.04, sigma=0.0023, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n * 4, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] < -0.3][:n]
    p = np.array([0.01, -0.02, 0.75]) + R * d
    z = p[:, 2] + rng.normal(0, sigma, n)
    return p / p[:, 2:3] * z[:, None]


def best_of(fn, repeat=7):
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def best_interleaved(fns: dict, repeat=7) -> dict:
    """The best time of each of ``fns`` over ``repeat`` rounds that call them in turn: a machine
    whose speed drifts (a shared VM) then slows each of them alike, where timing one after the
    other put the baseline and the method in different phases of the drift."""
    for fn in fns.values():
        fn()
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeat):
        for name, fn in fns.items():
            t = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t)
    return best


def lstsq_loop(pts, r=0.015):
    tree = cKDTree(pts)
    out = np.empty(len(pts))
    for i, p in enumerate(pts):
        nb = pts[tree.query_ball_point(p, r)]
        A = np.column_stack([2 * nb, np.ones(len(nb))])
        sol = np.linalg.lstsq(A, (nb ** 2).sum(axis=1), rcond=None)[0]
        out[i] = np.sqrt(sol[3] + sol[:3] @ sol[:3])
    return out


def tangent_fit_loop(pts, query, r=0.015):
    """The default's height-field fit at each query point, one point at a time
    (:func:`fit_patch`: neighbours, normal, the cut across it, a 6-column lstsq)."""
    tree = cKDTree(pts)
    return np.array([fit_patch(pts[tree.query_ball_point(p, PRESELECT * r)], p, r)[0] for p in query])


def main():
    pts = apple_cloud()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))

    def labels_only():
        k, se, _, gauge = smoothed_curvature(pts, 0.015, noise_floor=None)   # the default margins
        return label_from_curvature(k, 25.0, se, margins_for_noise(gauge)[0])

    assert (labels_only() == label_cloud(pts).label).all()
    best = best_interleaved({"o3d": lambda: pc.estimate_normals(o3d.geometry.KDTreeSearchParamRadius(0.015)),
                             "robust": lambda: label_cloud(pts), "labels": labels_only,
                             "paper": lambda: label_cloud(pts, method="paper")})
    t_o3d, t_robust, t_labels, t_paper = (best[k] for k in ("o3d", "robust", "labels", "paper"))
    t_loop = best_of(lambda: lstsq_loop(pts), repeat=2)
    anchors = pts[anchor_subset(pts, 0.015 * ANCHOR_SPACING)]
    # the loop computes what the default computes at its anchors
    assert np.allclose(tangent_fit_loop(pts, anchors), local_quadric_fits(pts, anchors, 0.015)[0], rtol=1e-6,
                       atol=1e-6, equal_nan=True)
    t_tangent_loop = best_of(lambda: tangent_fit_loop(pts, pts), repeat=1)
    t_anchor_loop = best_of(lambda: tangent_fit_loop(pts, anchors), repeat=1)
    print(f"points: {len(pts)}")
    print(f"open3d estimate_normals(r=15mm): {t_o3d * 1e3:8.1f} ms")
    print(f"label_cloud robust:              {t_robust * 1e3:8.1f} ms   ratio vs open3d {t_robust / t_o3d:5.2f} (target <= 1.0)")
    print(f"  of which the labels alone:     {t_labels * 1e3:8.1f} ms   (the rest is the pick)")
    print(f"label_cloud paper:               {t_paper * 1e3:8.1f} ms   ratio vs open3d {t_paper / t_o3d:5.2f}")
    print(f"per-point lstsq loop:            {t_loop * 1e3:8.1f} ms   speed-up robust {t_loop / t_robust:5.1f}x, "
          f"paper {t_loop / t_paper:5.1f}x (target >= 50x); labels alone {t_loop / t_labels:5.1f}x")
    # for reference, not the target: robust fits only at its anchors, so part of this speed-up
    # is fitting less, not vectorising
    print(f"per-point loop of robust's fit:  {t_tangent_loop * 1e3:8.1f} ms   speed-up robust {t_tangent_loop / t_robust:5.1f}x; "
          f"the same loop at its {len(anchors)} anchors only {t_anchor_loop * 1e3:.1f} ms, {t_anchor_loop / t_robust:.1f}x")


if __name__ == "__main__":
    keep_heap_warm()  # the allocator policy of the CLI and its workers
    main()
