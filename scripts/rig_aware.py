#!/usr/bin/env python3
"""Rig-aware sampling, measured: for each bundled rig and block size, streams the same
10 simulated minutes (18,000 frames at 30 fps, seed 1, virtual servos) with the rig's limits
projected into every pass (`tedi-sim stream`'s default with a rig) and without
(`--no-rig-limits`), and prints a Markdown table of

- limit hits: model frames whose target a servo clamped to a soft limit, and their fraction
  of all servo-frames;
- liveliness in servo space: each servo's variance of the angle it reached, as a ratio of the
  unaware stream's (the table gives the mean over servos, the lowest, and the summed
  variances' ratio).

    python3 scripts/rig_aware.py [--frames 18000] [--out out/rig-aware] [--tedi-sim PATH]

Needs a release build of tedi-sim (`cargo build --release -p tedi-host-sim`). Standard
library only.
"""
import argparse
import csv
import os
import re
import statistics
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def stream(exe, out, rig, block, frames, aware):
    args = [exe, "stream", out, "--frames", str(frames), "--rig", rig, "--servo", "sim",
            "--block", str(block), "--gif-seconds", "1"]
    if not aware:
        args.append("--no-rig-limits")
    run = subprocess.run(args, capture_output=True, text=True)
    if run.returncode != 0:
        sys.exit(f"{' '.join(args)} failed:\n{run.stderr}")
    line = next((l for l in run.stdout.splitlines() if l.startswith("servos (sim)")), None)
    if line is None:
        sys.exit(f"no servo summary in:\n{run.stdout}")
    hits = [int(v) for v in re.search(r"limit hits \[([^\]]*)\]", line).group(1).split(",")]
    moved = re.search(r"(\d+) joints of predicted clean frames moved", run.stdout)
    with open(os.path.join(out, "servos.csv")) as f:
        rows = list(csv.DictReader(f))
    names = [c[:-len("_reached_deg")] for c in rows[0] if c.endswith("_reached_deg")]
    var = {n: statistics.pvariance([float(r[n + "_reached_deg"]) for r in rows]) for n in names}
    return {"hits": hits, "var": var, "names": names, "moved": int(moved.group(1)) if moved else 0}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=18000)
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "rig-aware"))
    ap.add_argument("--tedi-sim", default=os.path.join(ROOT, "target", "release", "tedi-sim"))
    a = ap.parse_args()
    print(f"`python3 scripts/rig_aware.py --frames {a.frames}`: {a.frames} frames "
          f"({a.frames / 1800:.0f} minutes at 30 fps), seed 1, the first primer, virtual servos\n")
    print("| rig | B | limit hits unaware | rig-aware | fewer by | servo variance rig-aware / unaware: "
          "mean, lowest (servo), summed | joints projected |")
    print("|---|---|---|---|---|---|---|")
    for rig in ["full-body-16", "upper-body"]:
        for block in [1, 4]:
            r = {}
            for aware in [False, True]:
                out = os.path.join(a.out, f"{rig}-b{block}-{'aware' if aware else 'unaware'}")
                r[aware] = stream(a.tedi_sim, out, rig, block, a.frames, aware)
            names = r[False]["names"]
            cells = a.frames * len(names)
            h0, h1 = sum(r[False]["hits"]), sum(r[True]["hits"])
            ratios = {n: r[True]["var"][n] / r[False]["var"][n] for n in names if r[False]["var"][n] > 0}
            low = min(ratios, key=ratios.get)
            summed = sum(r[True]["var"].values()) / sum(r[False]["var"].values())
            fewer = "all" if h1 == 0 else f"{h0 / h1:.0f}x"
            print(f"| {rig} | {block} | {h0} ({100 * h0 / cells:.2f}%) | {h1} ({100 * h1 / cells:.3f}%) | {fewer} "
                  f"| {statistics.mean(ratios.values()):.3f}, {ratios[low]:.3f} ({low}), {summed:.3f} "
                  f"| {r[True]['moved']} |")


if __name__ == "__main__":
    main()
