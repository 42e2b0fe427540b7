"""An rclpy peer of a node that serves several phones (`node.inputs`), as a user's script would be.

Plays one bag's /imu per namespace on NS/imu/data at the recorded timing (raw CDR), all at
once, and records each NS/odom and /diagnostics. The namespace named by --stop stops after
--stop-after seconds while the others play on for --seconds. Writes what it saw as JSON.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import Imu


def imu_of(bag, seconds):
    with AnyReader([Path(bag)]) as reader:
        conns = [c for c in reader.connections if c.topic == "/imu"]
        messages = [(t, bytes(raw)) for _, t, raw in reader.messages(connections=conns)]
    return [m for m in messages if m[0] - messages[0][0] <= seconds * 1e9]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--stream", nargs=2, action="append", metavar=("NAMESPACE", "BAG"), required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seconds", type=float, default=12.0, help="how long the streams play")
    ap.add_argument("--stop", help="the namespace that stops early")
    ap.add_argument("--stop-after", type=float, default=4.0)
    ap.add_argument("--linger", type=float, default=4.0, help="s to listen after the playing")
    ap.add_argument("--timeout", type=float, default=30.0, help="to find the node")
    args = ap.parse_args()

    rclpy.init()
    node = rclpy.create_node("crowd_player")
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    odoms = {ns: [] for ns, _ in args.stream}
    diagnostics = []
    plays = []
    for ns, bag in args.stream:
        seconds = args.stop_after if ns == args.stop else args.seconds
        pub = node.create_publisher(Imu, f"/{ns}/imu/data", qos_profile_sensor_data)
        plays.append((ns, pub, imu_of(bag, seconds)))

        def on_odom(m, ns=ns):
            odoms[ns].append(
                {
                    "stamp": m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                    "frame": m.header.frame_id,
                    "child": m.child_frame_id,
                    "x": m.pose.pose.position.x,
                    "y": m.pose.pose.position.y,
                }
            )

        node.create_subscription(Odometry, f"/{ns}/odom", on_odom, reliable)

    def on_diagnostics(m):
        for s in m.status:
            level = s.level if isinstance(s.level, int) else int.from_bytes(s.level, "little")
            diagnostics.append(
                {
                    "t": time.monotonic() - started[0],
                    "level": level,
                    "name": s.name,
                    "message": s.message,
                    "values": {kv.key: kv.value for kv in s.values},
                }
            )

    started = [time.monotonic()]
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, reliable)

    deadline = time.monotonic() + args.timeout
    while any(pub.get_subscription_count() == 0 for _, pub, _ in plays) or any(
        node.count_publishers(f"/{ns}/odom") == 0 for ns, _, _ in plays
    ):
        if time.monotonic() > deadline:
            print("the node did not appear on every namespace", file=sys.stderr)
            return 2
        rclpy.spin_once(node, timeout_sec=0.1)
    settle = time.monotonic() + 1.0
    while time.monotonic() < settle:
        rclpy.spin_once(node, timeout_sec=0.05)

    # One schedule over every stream: (due, stream, message).
    schedule = sorted(
        ((t - msgs[0][0]) * 1e-9, k, raw)
        for k, (_, _, msgs) in enumerate(plays)
        for t, raw in msgs
    )
    start = time.perf_counter()
    started[0] = time.monotonic()
    for due, k, raw in schedule:
        target = start + due
        while (now := time.perf_counter()) < target:
            rclpy.spin_once(node, timeout_sec=min(target - now, 0.005))
        plays[k][1].publish(raw)
    end = time.monotonic() + args.linger
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)

    out = {
        "odom": odoms,
        "published": {ns: len(msgs) for ns, _, msgs in plays},
        "diagnostics": diagnostics,
        "played_seconds": time.perf_counter() - start,
    }
    with open(args.out, "w") as f:
        json.dump(out, f)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
