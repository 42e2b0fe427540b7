"""The fusion check: does an EKF fusing /odom's twist and sparse fixes get the errors its
covariance predicts? (docs/evaluation.md, "Fusion check").

For each bag written by `inertial_odometry replay BAG --out OUT` (its /odom and the copied
/ground_truth/pose fixes), a filterpy EKF with state (x, y, psi): the position in the map and
the yaw from `odom` to the map. It predicts with every /odom message: the body twist turned into
`odom` by the message's orientation and into the map by psi, adding the message's linear twist
variance * dt^2 to the position and its angular variance * dt^2 to psi, as an EKF integrating
the twist does. It fuses one fix every --fuse-every seconds (the first fix, then the first one
that long after the last fused) and scores every other fix before the filter reaches it:
position error, and NEES under the filter's covariance plus the fix's own noise (2 when
calibrated). psi starts from the yaw that fits the fixes up to --fit-distance m from the first
(as `eval` aligns), which are then not scored.

Three covariances of the same messages:
- published: the messages' own (the error model);
- constant: every message's linear twist variance --constant-std^2, each taken as independent,
  as the odometry published before the error model;
- oracle: the constant scaled by the one factor that makes the mean held-back NEES 2 on these very
  fixes: a bound that no method reaches, not a method.
All three share the published yaw variance, so they differ in the twist alone.

Usage: fusion_check.py --constant-std S [--fuse-every 30] [--fix-std 0.5] [--json OUT] BAG...
Prints one table; --json writes the figures (`-`: to stdout, the table then to stderr).
"""
import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from rosbags.highlevel import AnyReader


def quat_rotate(q, v):
    """Rotates v by the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def read(bag):
    """The /odom messages as (t, horizontal odom velocity, position, linear var, angular var) and
    the fixes as (t, x, y), both in stamp order."""
    odom, fixes = [], []
    with AnyReader([Path(bag)]) as reader:
        for conn, _, raw in reader.messages(connections=reader.connections):
            msg = reader.deserialize(raw, conn.msgtype)
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            if conn.topic == "/odom":
                o = msg.pose.pose.orientation
                lin = msg.twist.twist.linear
                v = quat_rotate((o.x, o.y, o.z, o.w), np.array([lin.x, lin.y, lin.z]))[:2]
                p = msg.pose.pose.position
                c = msg.twist.covariance
                odom.append((t, v, np.array([p.x, p.y]), c[0], c[35]))
            elif conn.topic == "/ground_truth/pose":
                fixes.append((t, msg.pose.position.x, msg.pose.position.y))
    odom.sort(key=lambda m: m[0])
    fixes.sort()
    return odom, fixes


def fit_yaw(pairs):
    """The yaw turning each a onto its b in least squares."""
    dot = sum(a @ b for a, b in pairs)
    cross = sum(a[0] * b[1] - a[1] * b[0] for a, b in pairs)
    return math.atan2(cross, dot)


def rot(psi):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def odom_position_at(odom, t):
    ts = [m[0] for m in odom]
    i = int(np.searchsorted(ts, t))
    i = min(max(i, 1), len(odom) - 1)
    (t0, _, p0, _, _), (t1, _, p1, _, _) = odom[i - 1], odom[i]
    f = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
    return p0 + (p1 - p0) * f


def run(odom, fixes, args, linear_var):
    """Filters one bag; returns the held-back fixes' (error, NEES) pairs. `linear_var(m)` is the
    linear twist variance the filter takes for message m."""
    first = fixes[0]
    origin = odom_position_at(odom, first[0])
    fitted = []
    for f in fixes[1:]:
        fitted.append(f)
        if math.hypot(f[1] - first[1], f[2] - first[2]) >= args.fit_distance and len(fitted) >= 2:
            break
    psi = fit_yaw(
        [(odom_position_at(odom, f[0]) - origin, np.array([f[1] - first[1], f[2] - first[2]]))
         for f in fitted]
    )
    ekf = ExtendedKalmanFilter(dim_x=3, dim_z=2)
    ekf.x = np.array([first[1], first[2], psi])
    ekf.P = np.diag([args.fix_std**2, args.fix_std**2, 0.0])
    ekf.R = np.eye(2) * args.fix_std**2
    skip = {f[0] for f in fitted}
    last_fused = first[0]
    scored = []
    pending = list(fixes[1:])
    last_t = first[0]
    for m in odom:
        t, v, _, _, angular_var = m
        if t <= last_t:
            continue
        # The fixes the filter has reached: scored before it moves on, or fused.
        while pending and pending[0][0] <= t:
            ft, fx, fy = pending.pop(0)
            if ft - last_fused >= args.fuse_every:
                ekf.update(np.array([fx, fy]), HJacobian=lambda x: np.eye(2, 3), Hx=lambda x: x[:2])
                last_fused = ft
            elif ft not in skip:
                e = ekf.x[:2] - np.array([fx, fy])
                s = ekf.P[:2, :2] + ekf.R
                scored.append((float(np.linalg.norm(e)), float(e @ np.linalg.solve(s, e))))
        dt = t - last_t
        psi = ekf.x[2]
        jac = np.eye(3)
        jac[:2, 2] = rot(psi + math.pi / 2) @ v * dt
        ekf.x = ekf.x + np.append(rot(psi) @ v * dt, 0.0)
        q = linear_var(m) * dt * dt
        ekf.P = jac @ ekf.P @ jac.T + np.diag([q, q, angular_var * dt * dt])
        last_t = t
    return scored


def summary(scored):
    errors = [e for bag in scored for e, _ in bag]
    nees = [n for bag in scored for _, n in bag]
    return {
        "fixes": len(errors),
        "mean_error_m": float(np.mean(errors)),
        "mean_nees": float(np.mean(nees)),
        # The 2-D 1-sigma region: NEES under chi-square(2)'s 68.27 % quantile.
        "within_68": float(np.mean([n <= -2.0 * math.log(1.0 - 0.6827) for n in nees])),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bags", nargs="+")
    ap.add_argument("--constant-std", type=float, required=True)
    ap.add_argument("--fuse-every", type=float, default=30.0)
    ap.add_argument("--fix-std", type=float, default=0.5)
    ap.add_argument("--fit-distance", type=float, default=10.0)
    ap.add_argument("--json")
    args = ap.parse_args()
    data = [read(b) for b in args.bags]
    data = [(o, f) for o, f in data if len(o) > 2 and len(f) > 2]
    if not data:
        sys.exit("no bag with /odom and at least three fixes")
    constant = args.constant_std**2

    def all_runs(var):
        return [run(o, f, args, var) for o, f in data]

    out = {
        "published": summary(all_runs(lambda m: m[3])),
        "constant": summary(all_runs(lambda m: constant)),
    }
    lo, hi = math.log(1e-2), math.log(1e5)
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        if summary(all_runs(lambda m: constant * math.exp(mid)))["mean_nees"] > 2.0:
            lo = mid
        else:
            hi = mid
    scale = math.exp(0.5 * (lo + hi))
    out["oracle"] = summary(all_runs(lambda m: constant * scale))
    out["oracle"]["scale"] = scale
    table = sys.stderr if args.json == "-" else sys.stdout
    print(f"{len(data)} bags, one fix fused every {args.fuse_every:.0f} s, fix std {args.fix_std} m", file=table)
    print(f"{'covariance':<12} {'fixes':>6} {'mean error m':>13} {'mean NEES':>10} {'within 68 %':>12}", file=table)
    for k, v in out.items():
        print(f"{k:<12} {v['fixes']:>6} {v['mean_error_m']:>13.3f} {v['mean_nees']:>10.2f} {100 * v['within_68']:>11.1f}%", file=table)
    print(f"oracle scale of the constant variance: {scale:.1f}", file=table)
    if args.json == "-":
        print(json.dumps(out))
    elif args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
