"""Opens a bag written by `inertial_odometry replay` with three independent readers.

rosbags (AnyReader), Foxglove's mcap-ros2-support, and evo (`evo_traj bag2`) must each read every
/odom, /velocity, /path and ground-truth message. Prints one JSON line of what each reader saw.
Usage: check_bag.py BAGDIR
"""
import json
import os
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

bag = Path(sys.argv[1])
seen = {}

with AnyReader([bag]) as reader:
    rosbags_counts = {}
    for conn, _, raw in reader.messages(connections=reader.connections):
        msg = reader.deserialize(raw, conn.msgtype)
        rosbags_counts[conn.topic] = rosbags_counts.get(conn.topic, 0) + 1
        if conn.topic == "/odom":
            assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
            assert len(msg.twist.covariance) == 36
        if conn.topic == "/velocity":
            assert msg.header.frame_id == "base_link" and msg.twist.covariance[0] > 0
    seen["rosbags"] = rosbags_counts
    seen["rosbags_types"] = {c.topic: c.msgtype for c in reader.connections}

mcap_counts = {}
(mcap_file,) = bag.glob("*.mcap")
with open(mcap_file, "rb") as f:
    for _, channel, _, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
        mcap_counts[channel.topic] = mcap_counts.get(channel.topic, 0) + 1
        if channel.topic == "/path":
            assert decoded.header.frame_id == "odom"
seen["mcap_ros2"] = mcap_counts

evo_traj = Path(sys.executable).parent / "evo_traj"
env = dict(os.environ, MPLBACKEND="Agg")
out = subprocess.run(
    [str(evo_traj), "bag2", str(bag), "/odom", "/ground_truth/pose"],
    capture_output=True, text=True, env=env, cwd=bag.parent,
)
if out.returncode != 0:
    sys.exit(f"evo_traj failed:\n{out.stdout}\n{out.stderr}")
evo = {}
for line in out.stdout.splitlines():
    # evo_traj prints e.g. "name:	odom" then "infos:	2367 poses, 118.300m path length, 118.300s duration"
    if "poses" in line and "path length" in line:
        evo.setdefault("poses", []).append(int(line.split("poses")[0].split()[-1]))
seen["evo_traj"] = evo
print(json.dumps(seen))
