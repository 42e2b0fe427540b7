"""A plain Eclipse Cyclone DDS peer (no ROS libraries): the ROS 2 types written out as IDL
structs with their DDS names, as any DDS application would. Publishes a bag's /imu as `rt/imu/data`
and reads `rt/odom`; writes what it received as JSON.

Stays on loopback through CYCLONEDDS_URI (interface lo, no multicast, peer 127.0.0.1).
"""

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

CONFIG = """<CycloneDDS><Domain Id="any"><General>
<Interfaces><NetworkInterface name="lo"/></Interfaces><AllowMulticast>false</AllowMulticast>
</General><Discovery><Peers><Peer address="127.0.0.1"/></Peers>
<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>20</MaxAutoParticipantIndex>
</Discovery></Domain></CycloneDDS>"""
os.environ["CYCLONEDDS_URI"] = CONFIG

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import array, float64, int32, uint32  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist
    covariance: array[float64, 36]


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


@dataclass
class Imu(IdlStruct, typename="sensor_msgs::msg::dds_::Imu_"):
    header: Header
    orientation: Quaternion
    orientation_covariance: array[float64, 9]
    angular_velocity: Vector3
    angular_velocity_covariance: array[float64, 9]
    linear_acceleration: Vector3
    linear_acceleration_covariance: array[float64, 9]


def imu_of(m):
    v3 = lambda v: Vector3(v.x, v.y, v.z)  # noqa: E731
    q = m.orientation
    return Imu(
        header=Header(Time(m.header.stamp.sec, m.header.stamp.nanosec), m.header.frame_id),
        orientation=Quaternion(q.x, q.y, q.z, q.w),
        orientation_covariance=list(m.orientation_covariance),
        angular_velocity=v3(m.angular_velocity),
        angular_velocity_covariance=list(m.angular_velocity_covariance),
        linear_acceleration=v3(m.linear_acceleration),
        linear_acceleration_covariance=list(m.linear_acceleration_covariance),
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bag", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--timeout", type=float, default=30.0)
    args = ap.parse_args()

    with AnyReader([Path(args.bag)]) as reader:
        conns = [c for c in reader.connections if c.topic == "/imu"]
        msgs = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=conns)]
    msgs = [m for m in msgs if m[0] - msgs[0][0] <= args.seconds * 1e9]

    dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
    writer = DataWriter(dp, Topic(dp, "rt/imu/data", Imu), qos=Qos(Policy.Reliability.BestEffort))
    reader = DataReader(
        dp,
        Topic(dp, "rt/odom", Odometry),
        qos=Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(1000)),
    )
    deadline = time.monotonic() + args.timeout
    while not writer.get_matched_subscriptions() or not reader.get_matched_publications():
        if time.monotonic() > deadline:
            print("no match with the node", file=sys.stderr)
            return 2
        time.sleep(0.05)
    time.sleep(1.0)

    received = []
    start, first = time.perf_counter(), msgs[0][0]
    for t, m in msgs:
        while time.perf_counter() < start + (t - first) * 1e-9:
            time.sleep(0.001)
        writer.write(imu_of(m))
        received.extend(reader.take(N=100))
    quiet = time.monotonic()
    while time.monotonic() - quiet < 2.0:
        got = reader.take(N=100)
        if got:
            received.extend(got)
            quiet = time.monotonic()
        time.sleep(0.02)

    with open(args.out, "w") as f:
        json.dump(
            {
                "imu_published": len(msgs),
                "odom": [
                    {
                        "stamp": o.header.stamp.sec * 1_000_000_000 + o.header.stamp.nanosec,
                        "frame": o.header.frame_id,
                        "child": o.child_frame_id,
                        "x": o.pose.pose.position.x,
                        "y": o.pose.pose.position.y,
                        "twist_var": o.twist.covariance[0],
                    }
                    for o in received
                ],
            },
            f,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
