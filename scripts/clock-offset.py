"""Whether the fixes' stamps and an estimate's clock agree: the walk-yaw ATE of each method's dense
`/odom` read at the fixes' stamps shifted by tau, over a range of tau.

    for b in ../shared/data/ilc/val/*/; do for m in pdr ronin-resnet; do
      target/release/inertial_odometry replay $b --method $m --out OUT/$(basename $b).$m
    done; done
    .venv/bin/python scripts/clock-offset.py OUT

OUT holds `replay` output bags named BAG.METHOD (they carry the fixes as /ground_truth/pose). A
method whose ATE is lowest at tau > 0 lags the fixes by tau. Positions at shifted stamps beyond
the estimate's ends are held at its first or last pose, so every walk counts at every tau.
"""

import argparse
import glob
import os
import sys
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader


def read(bag):
    odom, fixes = [], []
    with AnyReader([Path(bag)]) as reader:
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            if connection.topic == "/odom":
                odom.append((t, msg.pose.pose.position.x, msg.pose.pose.position.y))
            elif connection.topic == "/ground_truth/pose":
                fixes.append((t, msg.pose.position.x, msg.pose.position.y))
    return np.array(odom), np.array(fixes)


def walk_yaw_ate(odom, fixes, tau):
    t = np.clip(fixes[:, 0] + tau, odom[0, 0], odom[-1, 0])
    e = np.stack([np.interp(t, odom[:, 0], odom[:, 1]), np.interp(t, odom[:, 0], odom[:, 2])], 1)
    e, w = e - e[0], fixes[:, 1:] - fixes[0, 1:]
    yaw = np.arctan2((e[:, 0] * w[:, 1] - e[:, 1] * w[:, 0]).sum(), (e * w).sum())
    c, s = np.cos(yaw), np.sin(yaw)
    return np.sqrt(((e @ np.array([[c, -s], [s, c]]).T - w) ** 2).sum(1).mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir")
    ap.add_argument("--taus", default="-0.4,-0.2,-0.1,0,0.1,0.2,0.4,0.6", help="seconds")
    args = ap.parse_args()
    taus = [float(t) for t in args.taus.split(",")]
    runs = {}
    for bag in sorted(glob.glob(os.path.join(args.dir, "*.*"))):
        if not os.path.isfile(os.path.join(bag, "metadata.yaml")):
            continue
        method = os.path.basename(bag).rsplit(".", 1)[1]
        odom, fixes = read(bag)
        if len(odom) > 1 and len(fixes) > 2:
            runs.setdefault(method, []).append((odom, fixes))
    if not runs:
        sys.exit(f"{args.dir}: no replay output bags BAG.METHOD with /odom and fixes")
    print("| method | walks | " + " | ".join(f"tau {t:+.1f} s" for t in taus) + " |")
    print("| --- | --- |" + " --- |" * len(taus))
    for method, walks in runs.items():
        ates = [np.mean([walk_yaw_ate(o, f, t) for o, f in walks]) for t in taus]
        print(f"| {method} | {len(walks)} | " + " | ".join(f"{a:.3f}" for a in ates) + " |")


if __name__ == "__main__":
    main()
