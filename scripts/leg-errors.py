"""Where the waypoint error of each method comes from: its leg errors split along and across
the walked leg, and the part of each it shares with a reference method (PDR by default).

    .venv/bin/python scripts/leg-errors.py DIR [--reference pdr]

DIR holds the aligned tracks `eval --tum DIR` writes (BAG.gt.tum, BAG.METHOD.tum: one line per
fix). Each leg is the displacement between consecutive fixes, the estimate turned by the yaw that
best fits the whole walk. Two methods that compute heading and speed in unrelated ways (a step
counter and a network) share an error only through what they share: the orientation's yaw, the
fixes, and the walk itself. A fix's error enters its two legs with opposite signs, so the
covariance of one method's leg with the other's next leg, -E[d_k . d'_k+1], estimates the fixes'
error variance (both axes) free of either method's own noise.
"""

import argparse
import glob
import os
import sys

import numpy as np


def track(path):
    return np.loadtxt(path, ndmin=2)[:, 1:3]


def leg_errors(estimate, truth):
    """Leg errors after the whole-walk yaw, and the unit vectors along each true leg."""
    de, dw = np.diff(estimate, axis=0), np.diff(truth, axis=0)
    yaw = np.arctan2((de[:, 0] * dw[:, 1] - de[:, 1] * dw[:, 0]).sum(), (de * dw).sum())
    c, s = np.cos(yaw), np.sin(yaw)
    err = de @ np.array([[c, -s], [s, c]]).T - dw
    along = dw / np.maximum(np.linalg.norm(dw, axis=1, keepdims=True), 1e-9)
    return err, along


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir")
    ap.add_argument("--reference", default="pdr")
    args = ap.parse_args()
    walks = sorted(glob.glob(os.path.join(args.dir, "*.gt.tum")))
    if not walks:
        sys.exit(f"{args.dir}: no BAG.gt.tum (write them with `eval --tum {args.dir}`)")
    methods = sorted(
        {os.path.basename(p).split(".")[-2] for p in glob.glob(os.path.join(args.dir, "*.tum"))}
        - {"gt"}
    )
    if args.reference not in methods:
        sys.exit(f"{args.dir}: no {args.reference} tracks (methods: {', '.join(methods)})")
    sums = {m: np.zeros(5) for m in methods}
    legs = 0
    for gt in walks:
        truth = track(gt)
        if len(truth) < 3:
            continue
        errors = {m: leg_errors(track(gt.replace(".gt.", f".{m}.")), truth) for m in methods}
        ref, u = errors[args.reference]
        v = np.stack([-u[:, 1], u[:, 0]], axis=1)
        ra, rc = (ref * u).sum(1), (ref * v).sum(1)
        for m, (e, _) in errors.items():
            a, c = (e * u).sum(1), (e * v).sum(1)
            # Each method's leg against the reference's next and previous leg.
            lag = (e[1:] * ref[:-1]).sum() + (e[:-1] * ref[1:]).sum()
            sums[m] += [(a * a).sum(), (c * c).sum(), (a * ra).sum(), (c * rc).sum(), lag / 2]
        legs += len(ra)
    print(f"{len(walks)} walks, {legs} legs; leg errors after the whole-walk yaw, m^2 per leg")
    print(f"| method | along | across | along shared with {args.reference} | across shared "
          f"| fixes' variance (-lag-1 covariance) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for m in methods:
        a, c, sa, sc, lag = sums[m] / legs
        if m == args.reference:
            print(f"| {m} | {a:.3f} | {c:.3f} | | | |")
        else:
            print(f"| {m} | {a:.3f} | {c:.3f} | {sa:.3f} ({100 * sa / a:.0f} %) | "
                  f"{sc:.3f} ({100 * sc / c:.0f} %) | {-lag:.3f} |")


if __name__ == "__main__":
    main()
