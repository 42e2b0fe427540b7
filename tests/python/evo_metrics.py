"""ATE and RTE of a TUM trajectory pair as evo's command-line tools compute them.

Usage: evo_metrics.py GT.tum EST.tum DELTA_FRAMES [DELTA_FRAMES ...]
Prints JSON: {"ape_rmse": ..., "rpe_rmse": {"DELTA": ...}}.
evo_ape: translation part, no alignment (our estimate is already RoNIN-aligned).
evo_rpe: translation part, delta in frames, all pairs.
"""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

gt, est, deltas = sys.argv[1], sys.argv[2], sys.argv[3:]
bindir = Path(sys.executable).parent
env = dict(os.environ, MPLBACKEND="Agg")


def rmse(cmd):
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if out.returncode != 0:
        sys.exit(f"{cmd} failed:\n{out.stdout}\n{out.stderr}")
    m = re.search(r"^\s*rmse\s+([0-9.eE+-]+)\s*$", out.stdout, re.M)
    if not m:
        sys.exit(f"no rmse in the output of {cmd}:\n{out.stdout}")
    return float(m.group(1))


result = {
    "ape_rmse": rmse([str(bindir / "evo_ape"), "tum", gt, est]),
    "rpe_rmse": {
        d: rmse([str(bindir / "evo_rpe"), "tum", gt, est, "-r", "trans_part", "-d", d, "-u", "f", "--all_pairs"])
        for d in deltas
    },
}
print(json.dumps(result))
