"""Direction error, along-track speed ratio and ATE of each method per Tyrex carry mode: where a
network points and how far it goes depend on the hold more than on the phone, so a held-out
group is read mode by mode (docs/experiments.md, 2026-12-25).

    python3 scripts/carry-modes.py EVAL.json [EVAL.json ...]

EVAL.json is what `eval --json` writes on dense ground truth; the carry mode is the last
`_`-separated part of a bag's name (`Jakob_Nexus5_Dist_Texting`). Means over the bags of each
mode, one table per method and file, in Markdown.
"""

import collections
import json
import sys

ORDER = ["AR", "Texting", "Phoning", "Swinging", "BackPocket", "FrontPocket", "RunningHand",
         "RunningPocket"]


def table(bags):
    by_mode = collections.defaultdict(list)
    for b in bags:
        by_mode[b["bag"].rsplit("_", 1)[-1]].append(b)
    modes = [m for m in ORDER if m in by_mode] + sorted(set(by_mode) - set(ORDER))
    rows = ["| carry mode | bags | direction deg | speed ratio | ATE m |",
            "| --- | --- | --- | --- | --- |"]
    for name, group in [(m, by_mode[m]) for m in modes] + [("all", bags)]:
        mean = lambda key: sum(b[key] for b in group) / len(group)
        rows.append(f"| {name} | {len(group)} | {mean('direction_error_deg'):.1f} | "
                    f"{mean('speed_ratio'):.2f} | {mean('ate'):.3f} |")
    return "\n".join(rows)


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for path in sys.argv[1:]:
        try:
            with open(path) as f:
                report = json.load(f)
        except (OSError, ValueError) as e:
            sys.exit(f"error: {path}: {e}")
        methods = collections.defaultdict(list)
        for b in report.get("bags", []):
            if "direction_error_deg" not in b or "speed_ratio" not in b:
                sys.exit(f"error: {path}: {b.get('bag')} has no direction error or speed ratio "
                         "(an eval of dense ground truth writes them)")
            methods[b["method"]].append(b)
        if not methods:
            sys.exit(f"error: {path}: no bags")
        for method, bags in methods.items():
            print(f"{path}: {method}\n\n{table(bags)}\n")


if __name__ == "__main__":
    main()
