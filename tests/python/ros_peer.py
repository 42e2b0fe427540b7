"""An rclpy peer of the inertial_odometry node, as a user's script would be.

Plays a bag's /imu on /imu/data (the node's default input) at its recorded timing (raw CDR, as rosbag2 would), records /odom, /velocity, /path and
/diagnostics, and reads the ROS graph and the node's parameters through rclpy. Writes what it saw
as JSON.
"""

import argparse
import json
import sys
import time

import rclpy
from geometry_msgs.msg import TwistWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import Parameter, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import Imu


def pose_of(p):
    return {
        "x": p.position.x,
        "y": p.position.y,
        "z": p.position.z,
        "q": [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w],
    }


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def parameter_value(v):
    # rcl_interfaces/ParameterType: 1 bool, 2 int, 3 double, 4 string, 8 double[]
    return {
        1: v.bool_value,
        2: v.integer_value,
        3: v.double_value,
        4: v.string_value,
        8: list(v.double_array_value),
    }.get(v.type)


def call(node, client, request, timeout=5.0):
    if not client.wait_for_service(timeout_sec=timeout):
        return None
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    return future.result()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bag", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--node", default="/inertial_odometry")
    ap.add_argument("--seconds", type=float, default=None, help="play only this much")
    ap.add_argument("--timeout", type=float, default=30.0, help="to find the node")
    ap.add_argument(
        "--blind",
        type=float,
        default=None,
        metavar="SECONDS",
        help="do not wait for the node: spin this long, play anyway and read no parameters "
        "(an intruder that cannot see a secured node)",
    )
    ap.add_argument(
        "--bad-every",
        type=int,
        default=0,
        help="every N messages also send a truncated payload, a copy with a NaN acceleration and "
        "the message before again (out of order)",
    )
    args = ap.parse_args()

    with AnyReader([__import__("pathlib").Path(args.bag)]) as reader:
        conns = [c for c in reader.connections if c.topic == "/imu"]
        messages = [(t, bytes(raw)) for _, t, raw in reader.messages(connections=conns)]
    if args.seconds is not None:
        messages = [m for m in messages if m[0] - messages[0][0] <= args.seconds * 1e9]

    rclpy.init()
    node = rclpy.create_node("imu_player")
    imu_pub = node.create_publisher(Imu, "/imu/data", qos_profile_sensor_data)
    odoms, paths = [], []
    last_rx = [time.monotonic()]

    def on_odom(m):
        last_rx[0] = time.monotonic()
        odoms.append(
            {
                "stamp": stamp_ns(m.header),
                "frame": m.header.frame_id,
                "child": m.child_frame_id,
                "pose": pose_of(m.pose.pose),
                "twist": [m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z],
                "pose_cov": list(m.pose.covariance),
                "twist_cov": list(m.twist.covariance),
            }
        )

    velocities = []

    def on_velocity(m):
        t = m.twist.twist.linear
        velocities.append(
            {
                "stamp": stamp_ns(m.header),
                "frame": m.header.frame_id,
                "twist": [t.x, t.y, t.z],
                "cov": m.twist.covariance[0],
            }
        )

    def on_path(m):
        last_rx[0] = time.monotonic()
        paths.append(
            {
                "stamp": stamp_ns(m.header),
                "frame": m.header.frame_id,
                "poses": len(m.poses),
                "last": pose_of(m.poses[-1].pose) if m.poses else None,
                "last_stamp": stamp_ns(m.poses[-1].header) if m.poses else None,
            }
        )

    diagnostics = []

    def on_diagnostics(m):
        for s in m.status:
            level = s.level if isinstance(s.level, int) else int.from_bytes(s.level, "little")
            diagnostics.append(
                {
                    "level": level,
                    "name": s.name,
                    "message": s.message,
                    "hardware_id": s.hardware_id,
                    "values": {kv.key: kv.value for kv in s.values},
                }
            )

    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, reliable)
    node.create_subscription(Odometry, "/odom", on_odom, reliable)
    node.create_subscription(TwistWithCovarianceStamped, "/velocity", on_velocity, reliable)
    node.create_subscription(Path, "/path", on_path, QoSProfile(depth=10))

    # Both directions matched before the first sample (volatile QoS loses what comes earlier).
    deadline = time.monotonic() + args.timeout
    while args.blind is None and (
        imu_pub.get_subscription_count() == 0 or node.count_publishers("/odom") == 0
    ):
        if time.monotonic() > deadline:
            print("the node did not appear", file=sys.stderr)
            return 2
        rclpy.spin_once(node, timeout_sec=0.1)
    settle = time.monotonic() + (1.0 if args.blind is None else args.blind)
    while time.monotonic() < settle:
        rclpy.spin_once(node, timeout_sec=0.05)

    start, first = time.perf_counter(), messages[0][0]
    late = 0.0
    for i, (t, raw) in enumerate(messages):
        target = start + (t - first) * 1e-9
        while (now := time.perf_counter()) < target:
            rclpy.spin_once(node, timeout_sec=min(target - now, 0.005))
        late = max(late, time.perf_counter() - target)
        imu_pub.publish(raw)
        if args.bad_every and i > 0 and i % args.bad_every == 0:
            imu_pub.publish(raw[:40])
            nan = deserialize_message(raw, Imu)
            nan.linear_acceleration.x = float("nan")
            imu_pub.publish(nan)
            imu_pub.publish(messages[i - 1][1])
    played = time.perf_counter() - start

    # The node flushes its path after 1 s without IMU; wait for the stream to dry up.
    last_rx[0] = time.monotonic()
    while time.monotonic() - last_rx[0] < 3.0:
        rclpy.spin_once(node, timeout_sec=0.1)

    fqn = args.node
    graph = {
        "nodes": [ns.rstrip("/") + "/" + n for n, ns in node.get_node_names_and_namespaces()],
        "topics": {name: types for name, types in node.get_topic_names_and_types()},
        "imu_subscribers": imu_pub.get_subscription_count(),
    }
    if args.blind is not None:
        with open(args.out, "w") as f:
            json.dump({"imu_published": len(messages), "odom": odoms, "graph": graph}, f)
        node.destroy_node()
        rclpy.shutdown()
        return 0
    names = call(node, node.create_client(ListParameters, fqn + "/list_parameters"), ListParameters.Request())
    param_names = sorted(names.result.names) if names else []
    got = call(
        node,
        node.create_client(GetParameters, fqn + "/get_parameters"),
        GetParameters.Request(names=param_names),
    )
    values = {n: parameter_value(v) for n, v in zip(param_names, got.values)} if got else {}
    described = call(
        node,
        node.create_client(DescribeParameters, fqn + "/describe_parameters"),
        DescribeParameters.Request(names=param_names),
    )
    descriptors = (
        {d.name: {"type": d.type, "read_only": d.read_only} for d in described.descriptors}
        if described
        else {}
    )
    # Every parameter set to the value it has, in one request; then one bad value.
    setter = node.create_client(SetParameters, fqn + "/set_parameters")
    same = call(
        node,
        setter,
        SetParameters.Request(
            parameters=[Parameter(name=n, value=v) for n, v in zip(param_names, got.values)] if got else []
        ),
    )
    set_results = (
        {n: {"successful": r.successful, "reason": r.reason} for n, r in zip(param_names, same.results)}
        if same
        else {}
    )
    bad = call(
        node,
        setter,
        SetParameters.Request(
            parameters=[Parameter(name="pipeline.stride", value=ParameterValue(type=2, integer_value=0))]
        ),
    )
    bad_reason = None if bad is None or bad.results[0].successful else bad.results[0].reason

    with open(args.out, "w") as f:
        json.dump(
            {
                "imu_published": len(messages),
                "played_seconds": played,
                "worst_lateness_seconds": late,
                "odom": odoms,
                "velocity": velocities,
                "diagnostics": diagnostics,
                "paths": paths,
                "graph": graph,
                "parameters": values,
                "descriptors": descriptors,
                "set_results": set_results,
                "bad_set_reason": bad_reason,
            },
            f,
        )
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
