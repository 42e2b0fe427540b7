"""The node under load for a long while, fed by rclpy as a user's driver would feed it.

Starts the release binary (`inertial_odometry run`, the paper network by default, every other
parameter at its default but `node.diagnostics_period`), plays a val bag's /imu on /imu/data at
RATE Hz for SECONDS, looping the walk, and records from the node's own /diagnostics, one report
a PERIOD: its RSS (/proc), IMU messages received against those published (lost), samples
dropped, and the latency p50 / p99 over the period. At the end it stops the node with SIGTERM
and reads its shutdown totals (every message, latency over the whole run).

  .venv/bin/python benches/soak.py --rate 200 --seconds 3600 --out runs/soak-200.json
  .venv/bin/python benches/soak.py --rate 200 --seconds 20 --busy 1 --period 20

--busy N starts N processes that spin (a core each) for the whole run: the node's latency with
cores taken. Each report also carries what else took the CPU over its period: the hypervisor's
steal and the node's own CPU (/proc), and how late the player ran; `--period 1` resolves a stall
to the second, and the summary lists the periods that lost messages beside those figures. Rates above the bag's repeat each sample (sample and hold) with stamps 1/RATE
apart, so the walk keeps its speed. Loopback only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
Prints a JSON line per period and writes them all to --out; `benches/soak_plot.py` plots them.
"""

import argparse
import json
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BAG = ROOT.parent / "shared/data/tyrex/val/Jakob_Nexus5_Dist_Texting"


def rss_kb(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def cpu_ticks(pid):
    """(steal, all) jiffies of the machine, and the node's user + system jiffies."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    with open(f"/proc/{pid}/stat") as f:
        # Fields after the command name (which may hold spaces): utime and stime are 14 and 15.
        fields = f.read().rsplit(")", 1)[1].split()
    return v[7], sum(v[:8]), int(fields[11]) + int(fields[12])


def bag_imu(bag):
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/imu"]
        return [(t, bytes(raw)) for _, t, raw in reader.messages(connections=conns)]


def stream(messages, rate):
    """One loop of the walk at `rate`: raw CDR payloads, each sample held until the next."""
    t0 = messages[0][0]
    span = (messages[-1][0] - t0) * 1e-9
    out, j = [], 0
    for k in range(int(span * rate)):
        t = t0 + int(k * 1e9 / rate)
        while j + 1 < len(messages) and messages[j + 1][0] <= t:
            j += 1
        out.append(messages[j][1])
    return out


def stamped(raw, ns):
    # CDR little-endian: 4-byte encapsulation header, then header.stamp {int32 sec, uint32 nanosec}.
    assert raw[:2] == b"\x00\x01", "little-endian CDR"
    return raw[:4] + struct.pack("<iI", ns // 1_000_000_000, ns % 1_000_000_000) + raw[12:]


def shutdown_totals(log):
    line = next((l for l in log.splitlines() if "stopping:" in l), None)
    if line is None:
        return None
    num = lambda pat: (m := re.search(pat, line)) and float(m.group(1))
    return {
        "received": num(r"(\d+) IMU messages"),
        "accepted": num(r"(\d+) accepted"),
        "dropped": num(r"(\d+) dropped"),
        "odometry": num(r"(\d+) odometry"),
        "p50_ms": num(r"p50 ([\d.]+) ms"),
        "p99_ms": num(r"p99 ([\d.]+) ms"),
    }


def lossy(reports, rate):
    """The reports over whose period messages were lost, with what else went on then. A report
    reads the player's count as it arrives, so up to 50 ms of messages are still in flight."""
    out, behind = [], 0
    for r in reports:
        now = r["published"] - r["received"]
        if now - behind > max(10, 0.05 * rate):
            keys = ["t_s", "p99_ms", "steal_pct", "node_cpu_pct", "player_late_max_ms"]
            out.append({"lost": now - behind, **{k: r[k] for k in keys}})
        behind = now
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=200.0, help="IMU messages a second")
    ap.add_argument("--seconds", type=float, default=3600.0, help="how long to play")
    ap.add_argument("--period", type=float, default=60.0, help="s per report (node.diagnostics_period)")
    ap.add_argument("--method", default="res2net-cbam")
    ap.add_argument("--busy", type=int, default=0, help="processes spinning beside the node")
    ap.add_argument(
        "-p", dest="params", action="append", default=[], metavar="NAME:=VALUE",
        help="a node parameter (as --ros-args -p takes it), e.g. -p node.threads:=0",
    )
    ap.add_argument("--domain", type=int, default=91)
    ap.add_argument("--bag", type=Path, default=BAG)
    ap.add_argument("--bin", type=Path, default=ROOT / "target/release/inertial_odometry")
    ap.add_argument("--out", type=Path, required=True, help="JSON: the reports and the totals")
    args = ap.parse_args()
    for path, what in [(args.bin, "the release binary (cargo build --release)"), (args.bag, "the bag")]:
        if not path.exists():
            sys.exit(f"error: {path} not found: {what}")

    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    loop = stream(bag_imu(args.bag), args.rate)

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Imu

    args.out.parent.mkdir(parents=True, exist_ok=True)
    log_path = args.out.with_suffix(".node.log")
    env = dict(os.environ)
    env.pop("RUST_LOG", None)
    node_proc = subprocess.Popen(
        [str(args.bin), "run", "--method", args.method, "--ros-args", "-p",
         f"node.diagnostics_period:={args.period}"]
        + [a for p in args.params for a in ("-p", p)],
        stdout=subprocess.DEVNULL,
        stderr=open(log_path, "w"),
        env=env,
    )
    busy = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)
    ]
    rclpy.init()
    node = rclpy.create_node("soak_player")
    pub = node.create_publisher(Imu, "/imu/data", qos_profile_sensor_data)
    published = [0]
    started = [None]
    reports = []
    # Ticks at the last report, and the player's worst lateness since (seconds).
    last_ticks = [None]
    late_since = [0.0]
    hz = os.sysconf("SC_CLK_TCK")

    def on_diagnostics(m):
        for s in m.status:
            if "IMU odometry" not in s.name or started[0] is None:
                continue
            v = {kv.key: kv.value for kv in s.values}
            lat = lambda k: None if v[k] == "none" else float(v[k])
            ticks = cpu_ticks(node_proc.pid)
            was = last_ticks[0] or ticks
            last_ticks[0] = ticks
            d_all = max(ticks[1] - was[1], 1)
            r = {
                "t_s": round(time.monotonic() - started[0], 1),
                "published": published[0],
                "received": int(v["IMU messages"]),
                "dropped": int(v["dropped"]),
                "odometry": int(v["odometry published"]),
                "p50_ms": lat("latency p50 (ms)"),
                "p99_ms": lat("latency p99 (ms)"),
                "rss_kb": rss_kb(node_proc.pid),
                "level": s.level if isinstance(s.level, int) else int.from_bytes(s.level, "little"),
                "message": s.message,
                "steal_pct": round(100 * (ticks[0] - was[0]) / d_all, 1),
                # Of one core, over the period (the machine's ticks count every core).
                "node_cpu_pct": round(100 * (ticks[2] - was[2]) * os.cpu_count() / d_all, 1),
                "player_late_max_ms": round(late_since[0] * 1e3, 1),
            }
            late_since[0] = 0.0
            reports.append(r)
            print(json.dumps(r), flush=True)

    node.create_subscription(
        DiagnosticArray, "/diagnostics", on_diagnostics,
        QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
    )
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()

    code = 0
    try:
        deadline = time.monotonic() + 60
        while pub.get_subscription_count() == 0:
            if time.monotonic() > deadline or node_proc.poll() is not None:
                sys.exit(f"error: the node did not appear (log: {log_path})")
            time.sleep(0.1)
        time.sleep(1.0)
        start = time.perf_counter()
        started[0] = time.monotonic()
        wall0 = time.time_ns()
        total = int(args.seconds * args.rate)
        late = 0.0
        for k in range(total):
            target = start + k / args.rate
            now = time.perf_counter()
            if target > now:
                time.sleep(target - now)
            behind = time.perf_counter() - target
            late = max(late, behind)
            late_since[0] = max(late_since[0], behind)
            pub.publish(stamped(loop[k % len(loop)], wall0 + int(k * 1e9 / args.rate)))
            published[0] += 1
        time.sleep(2.0)
    finally:
        for p in busy:
            p.kill()
        node_proc.send_signal(signal.SIGTERM)
        try:
            node_proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            node_proc.kill()
            code = 1
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()
    totals = shutdown_totals(log_path.read_text())
    result = {
        "rate_hz": args.rate,
        "seconds": args.seconds,
        "period_s": args.period,
        "method": args.method,
        "busy": args.busy,
        "params": args.params,
        "published": published[0],
        "player_late_max_ms": round(late * 1e3, 2),
        "node": totals,
        "lost": None if totals is None else published[0] - int(totals["received"]),
        "lossy_reports": lossy(reports, args.rate),
        "reports": reports,
    }
    args.out.write_text(json.dumps(result, indent=1))
    summary = {k: v for k, v in result.items() if k != "reports"}
    print(json.dumps(summary), flush=True)
    return code if totals is not None else 1


if __name__ == "__main__":
    sys.exit(main())
