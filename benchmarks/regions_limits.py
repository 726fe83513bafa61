"""How far single-frame labels can go: the default's curvature error split into noise and bias,
the balanced accuracy an estimator with a given error would reach, the best plain thresholds
on the default's own curvature (chosen on training scenes, scored on held-out ones), the
hyper-accurate sphere fit (one of the issue's candidates, and the truth's own estimator) on the
same noisy points, and what the truth's estimator reads from the visible noise-free surface
alone (the truth is fitted to the whole apple, hidden side and occluded cavity walls included).

    apple-suction synth /tmp/train --scenes 12 --seed 500 --frames 1 --format bag
    apple-suction synth /tmp/test8 --scenes 24 --seed 800 --frames 1 --format bag
    apple-suction synth /tmp/test9 --scenes 24 --seed 900 --frames 1 --format bag
    .venv/bin/python benchmarks/regions_limits.py --train /tmp/train --test /tmp/test8 /tmp/test9

Curvatures are in 1/m (convex > 0); the truth suitable band is -10 <= kappa <= 1000 / R_vs.
"""

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from apple_cli.evaluate import oracle_clouds, recording_truth
from apple_cli.recordings import open_recording
from apple_cli.regions import fit_local_spheres, label_from_curvature, margins_for_noise, smoothed_curvature

R_VS_MM = 25.0
PATCH_M = 0.015


def collect(folders):
    """Per point of the truth-cut first frames: truth curvature, the default's curvature and
    standard error on the noisy cloud, its labels with the margins of the cloud's noise gauge
    (the shipped rule), the hyper-accurate sphere fit there (signed towards the
    camera, the only outward direction a single view knows), the default's curvature on the
    noise-free points there, and the truth's fit (hyper-accurate sphere over the 15 mm ball) to
    those visible points alone."""
    cols = {"truth": [], "noisy": [], "se": [], "shipped": [], "noisy_hyper": [], "noise_free": [],
            "visible_truth": []}
    for rec_path in sorted(p for d in folders for p in Path(d).glob("*.bag")):
        truth = recording_truth(rec_path)
        with open_recording(rec_path) as rec:
            frame = next(iter(rec.frames(start=0, stop=1)))
        for k, (pts, _) in oracle_clouds(frame, truth).items():
            if len(pts) < 200:
                continue
            sel = truth.apple == k
            tpts = truth.point[sel].astype(np.float64)
            _, nn = cKDTree(tpts).query(pts)
            kappa, se, _, _ = smoothed_curvature(pts, PATCH_M)
            k_floor, se_floor, _, gauge = smoothed_curvature(pts, PATCH_M, noise_floor=None)
            shipped = label_from_curvature(k_floor, R_VS_MM, se_floor, margins_for_noise(gauge)[0])
            clean = smoothed_curvature(tpts, PATCH_M)[0]
            centre = np.asarray(truth.summary["apples"][k]["centre"], dtype=np.float64)
            visible = fit_local_spheres(tpts, PATCH_M, "hyper", outward=tpts - centre).curvature
            cols["truth"].append(1.0 / truth.radius[sel][nn].astype(np.float64))
            cols["noisy"].append(kappa)
            cols["se"].append(se)
            cols["shipped"].append(shipped)
            cols["noisy_hyper"].append(fit_local_spheres(pts, PATCH_M, "hyper", outward=-pts).curvature)
            cols["noise_free"].append(clean[nn])
            cols["visible_truth"].append(visible[nn])
    if not cols["truth"]:
        raise SystemExit(f"no synth recordings with truth in {', '.join(map(str, folders))}")
    return {key: np.concatenate(v) for key, v in cols.items()}


def balanced_accuracy(label, truth_label):
    return 0.5 * (label[truth_label].mean() + (~label[~truth_label]).mean())


def band(kappa, upper, lower):
    """Suitable where ``lower <= kappa <= upper`` (NaN: not)."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(kappa) & (kappa <= upper) & (kappa >= lower)


def best_band(kappa, truth_label):
    """(balanced accuracy, upper, lower) of the curvature limits that score best on these points."""
    best = (-1.0, None, None)
    for r_mm in np.arange(20.0, 34.01, 0.5):
        for lower in (-10.0, -5.0, -2.5, 0.0):
            score = balanced_accuracy(band(kappa, 1000.0 / r_mm, lower), truth_label)
            if score > best[0]:
                best = (score, 1000.0 / r_mm, lower)
    return best


def pct(x):
    return " ".join(f"{v:+.1f}" for v in np.nanpercentile(x, [5, 25, 50, 75, 95]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--train", nargs="+", required=True, help="synth folders to choose thresholds on")
    ap.add_argument("--test", nargs="+", required=True, help="held-out synth folders")
    args = ap.parse_args()
    train, test = collect(args.train), collect(args.test)
    t_suit = label_from_curvature(test["truth"], R_VS_MM)
    noise = test["noisy"] - test["noise_free"]
    bias = test["noise_free"] - test["truth"]
    print(f"held-out points {len(t_suit)}, truth-unsuitable {(~t_suit).sum()}")
    print(f"noise (noisy - noise-free estimate): std {np.nanstd(noise):.1f} 1/m, "
          f"median reported standard error {np.nanmedian(test['se']):.1f} 1/m")
    for name, m in (("suitable", t_suit), ("unsuitable convex", ~t_suit & (test["truth"] > 0)),
                    ("unsuitable concave", ~t_suit & (test["truth"] < 0))):
        print(f"  {name:<19} bias (noise-free - truth) percentiles 5/25/50/75/95: {pct(bias[m])}")
    cheek = t_suit & (test["truth"] > 20.0)   # the convex suitable surface, R 25-50 mm
    for name in ("noisy", "noisy_hyper"):
        err = test[name][cheek] - test["truth"][cheek]
        print(f"{'default' if name == 'noisy' else 'hyper-accurate sphere fit'} on the noisy points, cheeks (truth "
              f"20-40 1/m): median error {np.nanmedian(err):+.1f} 1/m, std {np.nanstd(err):.1f} 1/m")
    rng = np.random.default_rng(0)
    for sigma in (float(np.nanstd(noise)), 5.0, 3.0):
        score, upper, lower = best_band(test["truth"] + sigma * rng.standard_normal(len(t_suit)), t_suit)
        print(f"truth + N(0, {sigma:.1f}^2), best band [{lower:g}, {upper:.1f}]: balanced accuracy {score:.3f}")
    print(f"shipped rule (margins from each cloud's noise gauge): {balanced_accuracy(test['shipped'], t_suit):.3f}")
    _, upper, lower = best_band(train["noisy"], label_from_curvature(train["truth"], R_VS_MM))
    print(f"best plain band on the training scenes [{lower:g}, {upper:.1f}]: "
          f"held-out {balanced_accuracy(band(test['noisy'], upper, lower), t_suit):.3f}")
    _, upper, lower = best_band(train["noisy_hyper"], label_from_curvature(train["truth"], R_VS_MM))
    print(f"hyper-accurate fit, best plain band on the training scenes [{lower:g}, {upper:.1f}]: "
          f"held-out {balanced_accuracy(band(test['noisy_hyper'], upper, lower), t_suit):.3f}")
    score, upper, lower = best_band(test["noise_free"], t_suit)
    print(f"noise-free points, best band [{lower:g}, {upper:.1f}] (chosen on them): {score:.3f}")
    seen = label_from_curvature(test["visible_truth"], R_VS_MM)
    print(f"the truth's own fit to the visible noise-free points, the plain rule: "
          f"{balanced_accuracy(seen, t_suit):.3f} (TPR {seen[t_suit].mean():.3f}, TNR {(~seen[~t_suit]).mean():.3f})")


if __name__ == "__main__":
    main()
