"""Writes the fuzz targets' seed corpora from real recordings and documented formats.

Usage: seeds.py OUT_DIR   (run by scripts/fuzz.sh with .venv's Python)

- cdr_imu: /imu payloads of bags/mall-walk (a real phone walk);
- mcap, rosbag2: the walk's first 400 messages as a small MCAP (and with a metadata.yaml);
- ros_args: command lines from docs/node.md and docs/colcon.md;
- params_yaml: params/inertial_odometry.yaml;
- import_ilc: the head of each ILC raw trace in ../shared/data/ilc/raw (when it is there);
- import_oxiod, import_sensor_logger: rows in the layouts tests/offline/import.rs writes;
- import_ronin: tests/python/make_ronin.py's sequence.
Multi-file inputs are length-prefixed parts, as fuzz/src/lib.rs `parts` reads them.
"""
import io
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer

root = Path(__file__).resolve().parent.parent
out = Path(sys.argv[1])


def put(target, name, data):
    d = out / target
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(data if isinstance(data, bytes) else data.encode())


def parts(*files):
    data = b""
    for f in files[:-1]:
        data += struct.pack("<I", len(f)) + f
    return data + files[-1]


walk = next((root / "bags/mall-walk").glob("*.mcap"))
with open(walk, "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    buf = io.BytesIO()
    writer = Writer(buf)
    writer.start(profile="ros2", library="seeds.py")
    schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
    channel_ids = {
        cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
        for cid, c in summary.channels.items()
    }
    imu = 0
    for i, (schema, channel, message) in enumerate(reader.iter_messages(log_time_order=False)):
        if i >= 400:
            break
        writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time)
        if channel.topic == "/imu" and imu < 32:
            put("cdr_imu", f"imu{imu:02}", message.data)
            imu += 1
    writer.finish()
small = buf.getvalue()
put("mcap", "walk-head.mcap", small)
put("mcap", "truncated.mcap", small[: len(small) // 2])
metadata = (root / "bags/mall-walk/metadata.yaml").read_text()
metadata = metadata.replace(walk.name, "bag_0.mcap")
put("rosbag2", "walk-head", parts(metadata.encode(), small))

for i, line in enumerate(
    [
        "run --ros-args --params-file params/inertial_odometry.yaml -p method:=pdr "
        "-r __node:=walker_odometry -r __ns:=/walker -r imu/data:=/phone/imu",
        "run --method res2net-cbam --ros-args -p pipeline.stride:=20 -p output.velocity_std:=0.3 "
        "--log-level debug -e /inertial_odometry --",
        "replay bags/demo --out /tmp/x --method pdr,ronin-resnet --batch 1",
        "eval bags/mall-walk --method zero,pdr --perturb bounce=0.3,accel-gain=0.9",
        "run --ros-args -p inference.precision:=f32 -p pipeline.ahrs.gain:=[1, 2] -r a:b:=c",
    ]
):
    put("ros_args", f"line{i}", "\0".join(line.split(" ")))

put("params_yaml", "shipped.yaml", (root / "params/inertial_odometry.yaml").read_bytes())

ilc = root.parent / "shared/data/ilc/raw"
for trace in sorted(ilc.glob("*.txt"))[:3] if ilc.is_dir() else []:
    lines = trace.read_text(errors="replace").splitlines(keepends=True)
    head = [l for l in lines if l.startswith("#")] + [l for l in lines if not l.startswith("#")][:600]
    put("import_ilc", trace.stem, "".join(head))

# OxIOD syn rows: time, attitude (roll, pitch, yaw), rate, gravity and user acceleration (g),
# magnetic field; vi rows: time, header, translation, rotation (x, y, z, w).
imu_rows = "".join(
    f"1.4955e+11,0,1.5707963,1.5707963,0.1,0.2,0.3,0,-1,0,0.01,0,0,20,-5,40\n" for _ in range(20)
)
vi_rows = "".join(f"1.4955e+11,{55308 + i},{i / 100},0,0,0,0,0.3826834,0.9238795\n" for i in range(20))
put("import_oxiod", "upright", parts(imu_rows.encode(), vi_rows.encode()))

# Sensor Logger (Android layout): time in ns, seconds_elapsed, then the named columns.
t0 = 1_700_000_000_000_000_000
def csv(header, row):
    return header + "\n" + "".join(f"{t0 + i * 10_000_000},{i * 0.01},{row}\n" for i in range(50))
put(
    "import_sensor_logger",
    "android",
    parts(
        csv("time,seconds_elapsed,z,y,x", "0.01,0.02,0.03").encode(),
        csv("time,seconds_elapsed,z,y,x", "9.81,0.1,0.2").encode(),
        csv("time,seconds_elapsed,qz,qy,qx,qw,roll,pitch,yaw", "0,0,0,1,0,0,0").encode(),
        b"version,device name,recording time,platform,appVersion\n3,Pixel 7,2024-01-01_10-00-00,android,1.30\n",
    ),
)

with tempfile.TemporaryDirectory() as tmp:
    seq = Path(tmp) / "a000_1"
    subprocess.run([sys.executable, str(root / "tests/python/make_ronin.py"), str(seq)], check=True)
    put("import_ronin", "a000_1", parts((seq / "data.hdf5").read_bytes(), (seq / "info.json").read_bytes()))
