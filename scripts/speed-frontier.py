"""What a longer speed reading would cost a method in ATE on dense ground truth: the trade
between the path-length ratio and the ATE, with the estimate's headings kept and only its
speed changed.

    .venv/bin/python scripts/speed-frontier.py DIR METHOD

DIR holds the aligned tracks `eval --tum DIR` writes on dense ground truth (BAG.gt.tum,
BAG.METHOD.tum, one line per estimate on the same stamps). Each step of the estimate keeps its
direction and gets a new length, two ways:

- scaled: every step times one factor, what a calibration gain or a loss that lengthens every
  window uniformly does;
- toward the truth: each step's speed moved a share `a` of the way (in log) from the estimate's
  1-s speed to the truth's, `(true / estimated) ** a`; a = 1 is an oracle speed.

It prints, per variant, the mean ATE over the bags (the RMSE of position after the track is
re-integrated from the same start) and the median and mean ratio of path lengths. When only the
oracle's upper shares reach a ratio bound inside an ATE bound, no uniform lengthening can: the
speed reading itself has to improve.
"""

import argparse
import glob
import os

import numpy as np

# Samples over which a speed is measured: 1 s at the 20 Hz the estimates come at.
SPAN = 20


def track(path):
    return np.loadtxt(path, ndmin=2)[:, 1:3]


def speeds(p):
    """Each step's speed over the SPAN-sample chord centred on it (a shorter one at the ends)."""
    i = np.arange(len(p) - 1)
    a = np.maximum(0, i - SPAN // 2)
    b = np.minimum(len(p) - 1, i + SPAN // 2)
    return np.linalg.norm(p[b] - p[a], axis=1) / (b - a)


def score(bags, factor):
    """Mean ATE and median / mean path ratio with each bag's steps scaled by `factor`."""
    ates, ratios = [], []
    for truth, est in bags:
        steps = np.diff(est, axis=0) * factor(truth, est)[:, None]
        path = np.vstack([est[0], est[0] + np.cumsum(steps, axis=0)])
        ates.append(np.sqrt(np.mean(np.sum((path - truth) ** 2, axis=1))))
        true_length = np.linalg.norm(np.diff(truth, axis=0), axis=1).sum()
        ratios.append(np.linalg.norm(steps, axis=1).sum() / true_length)
    return np.mean(ates), np.median(ratios), np.mean(ratios)


def toward_truth(share):
    def factor(truth, est):
        ratio = speeds(truth) / np.maximum(speeds(est), 1e-3)
        return np.clip(ratio, 0.0, 5.0) ** share

    return factor


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dir")
    parser.add_argument("method")
    args = parser.parse_args()
    bags = []
    for gt in sorted(glob.glob(os.path.join(args.dir, "*.gt.tum"))):
        est = gt[: -len(".gt.tum")] + f".{args.method}.tum"
        if not os.path.exists(est):
            continue
        truth, estimate = track(gt), track(est)
        if len(truth) != len(estimate):
            raise SystemExit(f"{est}: {len(estimate)} lines against {len(truth)} in {gt}")
        if len(truth) > SPAN:
            bags.append((truth, estimate))
    if not bags:
        raise SystemExit(f"no BAG.gt.tum with a BAG.{args.method}.tum in {args.dir}")
    print(f"{len(bags)} bags; cells: mean ATE m / median, mean path ratio")
    print(f"{'variant':<22} {'ATE':>7} {'median':>7} {'mean':>7}")
    for s in (1.0, 1.1, 1.2, 1.3):
        ate, med, mean = score(bags, lambda truth, est: np.full(len(est) - 1, s))
        print(f"{f'scaled x{s:.1f}':<22} {ate:7.3f} {med:7.3f} {mean:7.3f}")
    for a in (0.25, 0.5, 0.75, 1.0):
        ate, med, mean = score(bags, toward_truth(a))
        print(f"{f'toward truth a={a:.2f}':<22} {ate:7.3f} {med:7.3f} {mean:7.3f}")


if __name__ == "__main__":
    main()
