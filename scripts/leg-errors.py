"""Where the waypoint error of each method comes from: its leg errors split along and across
the walked leg, and the part of each it shares with a reference method (PDR by default).

    .venv/bin/python scripts/leg-errors.py DIR [--reference pdr]

Then two checks of what the fixes' error alone explains: a perfect track scored against fixes
with that error (the waypoint ATE's floor), and a yaw rate fitted per walk beside the whole-walk
yaw (an orientation that drifts shows as rates beyond those the fixes' error alone fits).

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


def fit_yaw(a, b):
    """The yaw that turns the rows of a onto those of b in least squares."""
    return np.arctan2((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum(), (a * b).sum())


def turn(x, yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return x @ np.array([[c, -s], [s, c]]).T


def leg_errors(estimate, truth):
    """Leg errors after the whole-walk yaw, and the unit vectors along each true leg."""
    de, dw = np.diff(estimate, axis=0), np.diff(truth, axis=0)
    err = turn(de, fit_yaw(de, dw)) - dw
    along = dw / np.maximum(np.linalg.norm(dw, axis=1, keepdims=True), 1e-9)
    return err, along


def waypoint_ate(estimate, truth, legs=2, distance=10.0):
    """`eval`'s waypoint ATE: onto the first fix, turned by the first legs' yaw (docs/waypoints.md)."""
    e, w = estimate - estimate[0], truth - truth[0]
    far = np.nonzero(np.linalg.norm(w, axis=1) >= distance)[0]
    fitted = min(max(legs, far[0] if len(far) else len(w) - 1), len(w) - 1)
    yaw = fit_yaw(e[1 : fitted + 1], w[1 : fitted + 1])
    return np.sqrt(((turn(e, yaw) - w) ** 2).sum(1).mean())


RATES = np.linspace(-0.02, 0.02, 401)


def drift_rate(stamps, estimate, truth):
    """The yaw rate (rad/s) that, taken out of the estimate's legs, fits them best."""
    de, dw = np.diff(estimate, axis=0), np.diff(truth, axis=0)
    mid = (stamps[1:] + stamps[:-1]) / 2 - stamps[0]

    def misfit(rate):
        d = np.stack([turn(x[None], -rate * t)[0] for t, x in zip(mid, de)])
        return ((turn(d, fit_yaw(d, dw)) - dw) ** 2).sum()

    return RATES[np.argmin([misfit(r) for r in RATES])]


def checks(walks, methods, fix_variance, rng):
    sigma = np.sqrt(fix_variance / 2)
    fixes = [np.loadtxt(g, ndmin=2) for g in walks]
    floor = [waypoint_ate(f[:, 1:3], f[:, 1:3] + rng.normal(0, sigma, f[:, 1:3].shape))
             for _ in range(20) for f in fixes]
    print(f"\nfixes' error {sigma:.2f} m an axis: a perfect track scores waypoint ATE "
          f"{np.mean(floor):.2f} m (20 draws a walk)")
    rms = lambda r: np.degrees(np.sqrt(np.mean(np.square(r)))) * 60
    noise = [drift_rate(f[:, 0], f[:, 1:3], f[:, 1:3] + rng.normal(0, sigma, f[:, 1:3].shape))
             for _ in range(5) for f in fixes]
    print(f"yaw rate fitted per walk, RMS: {rms(noise):.0f} deg/min from the fixes' error alone")
    rates = {}
    for m in methods:
        rates[m] = [drift_rate(f[:, 0], track(g.replace(".gt.", f".{m}.")), f[:, 1:3])
                    for g, f in zip(walks, fixes)]
        shared = np.corrcoef(rates[m], rates[methods[0]])[0, 1]
        print(f"  {m}: {rms(rates[m]):.0f} deg/min"
              + (f", correlated {shared:.2f} with {methods[0]}'s" if m != methods[0] else ""))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir")
    ap.add_argument("--reference", default="pdr")
    ap.add_argument("--checks", action="store_true",
                    help="also the floor and yaw-rate checks (a minute or two)")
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
    walks = [g for g in walks if len(track(g)) >= 3]
    for gt in walks:
        truth = track(gt)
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
    if args.checks:
        others = [m for m in methods if m != args.reference]
        fix_variance = -np.mean([sums[m][4] / legs for m in others])
        checks(walks, [args.reference] + others, fix_variance, np.random.default_rng(0))


if __name__ == "__main__":
    main()
