"""Plots `benches/soak.py` runs: RSS, latency p50 / p99 and IMU messages not yet received, per
report (published by the player minus received by the node when the report came: lost plus in
flight; the exact loss, from the node's shutdown totals, is in each column's title).

  .venv/bin/python benches/soak_plot.py runs/soak-200.json runs/soak-1000.json --out docs/soak.svg
"""

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def per_period(run):
    """Minutes since the stream began and what each report measured over its period."""
    return [
        (r["t_s"] / 60, r["rss_kb"] / 1024, r["p50_ms"], r["p99_ms"], r["published"] - r["received"])
        for r in run["reports"]
    ]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    runs = [json.loads(p.read_text()) for p in args.runs]
    fig, axes = plt.subplots(3, len(runs), figsize=(5 * len(runs), 7), sharex="col", squeeze=False)
    for col, run in enumerate(runs):
        rows = per_period(run)
        t = [r[0] for r in rows]
        top, mid, low = axes[0][col], axes[1][col], axes[2][col]
        top.set_title(
            f"{run['method']}, {run['rate_hz']:.0f} Hz, {run['seconds'] / 60:.0f} min"
            + (f", {run['busy']} core(s) busy" if run["busy"] else "")
            + f"\n{run['published']} published, {run['lost']} lost",
            fontsize=10,
        )
        top.plot(t, [r[1] for r in rows], "k.-")
        top.set_ylabel("RSS (MiB)")
        top.set_ylim(0, max(r[1] for r in rows) * 1.2)
        mid.plot(t, [r[2] for r in rows], ".-", label="p50")
        mid.plot(t, [r[3] for r in rows], ".-", label="p99")
        mid.axhline(50, color="r", lw=0.8, ls="--", label="50 ms")
        mid.set_ylabel(f"latency per {run['period_s']:.0f} s (ms)")
        mid.set_ylim(0, max(55, max(r[3] for r in rows) * 1.1))
        mid.legend(loc="lower right", fontsize=8)
        low.bar(t, [r[4] for r in rows], width=0.6 * run["period_s"] / 60, color="C3")
        low.set_ylabel("published - received")
        low.set_xlabel("minutes since the stream began")
        low.set_ylim(0, max(2, *(r[4] for r in rows)) * 1.2)
    fig.tight_layout()
    fig.savefig(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
