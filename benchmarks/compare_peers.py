"""Paired target-view PSNR of one tool in two ``bench_peers.py`` JSON files, per set and ratio.

For a change that must not cost quality: run ``bench_peers.py`` with the change into a new
JSON seeded with the old run's dense and splat-transform entries, then compare the two on
the scenes both hold. Prints, per set and ratio, the mean PSNR of each run, the mean paired
difference (new - old) with its standard error, how many scenes the new run is ahead on, the
new run's lead over splat-transform, and each run's time per file.

Usage::

    python benchmarks/compare_peers.py OLD.json NEW.json [--tool phgs] [--old-tool phgs]
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--tool", default="phgs", help="tool name in the new JSON")
    ap.add_argument("--old-tool", default=None, help="tool name in the old JSON (default: --tool)")
    args = ap.parse_args()
    old_tool = args.old_tool or args.tool
    old = json.loads(args.old.read_text())["sets"]
    new = json.loads(args.new.read_text())["sets"]
    print("| set | r | scenes | old | new | new - old | ahead | new - splat-transform |")
    print("|---|---|---|---|---|---|---|---|")
    for name, rows in new.items():
        ratios = sorted(
            {
                float(k.split("@")[1])
                for r in rows.values()
                for k in r
                if k.startswith(args.tool + "@")
            }
        )
        for r in ratios:
            pairs = [
                (old[name][s][f"{old_tool}@{r}"]["psnr"], row[f"{args.tool}@{r}"]["psnr"],
                 row.get(f"splat-transform@{r}", {}).get("psnr"))
                for s, row in rows.items()
                if f"{args.tool}@{r}" in row and f"{old_tool}@{r}" in old.get(name, {}).get(s, {})
            ]  # fmt: skip
            if not pairs:
                continue
            d = [b - a for a, b, _ in pairs]
            se = statistics.stdev(d) / len(d) ** 0.5 if len(d) > 1 else 0.0
            # A set scored without splat-transform (its files differ from the run's) has no lead.
            leads = [b - c for _, b, c in pairs if c is not None]
            lead = f"{statistics.mean(leads):+.3f}" if len(leads) == len(pairs) else "n/a"
            print(
                f"| {name} | {r:g} | {len(pairs)} | {statistics.mean(a for a, _, _ in pairs):.3f} "
                f"| {statistics.mean(b for _, b, _ in pairs):.3f} | {statistics.mean(d):+.4f} "
                f"+- {se:.4f} | {sum(x > 0 for x in d)}/{len(d)} | {lead} |"
            )


if __name__ == "__main__":
    main()
