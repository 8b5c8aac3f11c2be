#!/usr/bin/env python3
"""Per-seed figures of one schedule across `tedi-weights eval --seeds N` reports, and how many
eval streams meet the acceptance's two criteria (lowest 500-frame block at least 0.5 of the data's
mean running variance, network foot skating at most 2x the data's), also counting only those
whose lowest hip stays at or above the cmu-dance clips' lowest (0.24 m, `scripts/root_height.py`).
Reports that have it also give the support-point skating (the lowest contact point's speed,
which reads no contact label) over the data's, and the streams that meet both criteria with it
in place of the label-based figure, and the mean root travel (m/s over 5-frame spans).

    python3 scripts/seed_table.py --schedule 8,56,1 models/default/eval research/skating/seed2-scratch

Each argument is a folder with a report.json (or the file itself). `--schedule H,SLOTS,B`
picks the schedule (default 8,56,1, the default model's) and `--eta ETA,LEVELS` its sampler
(default 1,0: DDPM; `0.7,16` is DDIM eta 0.7 at levels 1-16); `--hip` changes the hip floor.
"""
import argparse
import json
import os


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("reports", nargs="+")
    ap.add_argument("--schedule", default="8,56,1")
    ap.add_argument("--eta", default="1,0")
    ap.add_argument("--hip", type=float, default=0.24)
    args = ap.parse_args()
    try:
        want = tuple(int(x) for x in args.schedule.split(","))
    except ValueError:
        want = ()
    if len(want) != 3:
        raise SystemExit(f"--schedule wants three integers H,SLOTS,B, got {args.schedule!r}")
    try:
        eta, eta_levels = args.eta.split(",")
        want_eta = (float(eta), int(eta_levels))
    except ValueError:
        raise SystemExit(f"--eta wants ETA,LEVELS (e.g. 0.7,16), got {args.eta!r}")
    print("| report | seeds: lowest block / skating x data / lowest hip m | both criteria | and hip | support-point skating x data, mean (min-max) | both, with support-point skating | root travel m/s, mean (data's) |")
    print("|---|---|---|---|---|---|---|")
    for path in args.reports:
        file = os.path.join(path, "report.json") if os.path.isdir(path) else path
        try:
            report = json.load(open(file))
        except (OSError, ValueError) as e:
            raise SystemExit(f"{file}: not a readable eval report.json ({e})")
        try:
            match = [
                s for s in report["schedules"]
                if (s["schedule"]["history"], s["schedule"]["slots"], s["schedule"]["block"]) == want
                and (s["schedule"].get("eta", 1.0), s["schedule"].get("eta_levels", 0)) == want_eta
            ]
        except (KeyError, TypeError) as e:
            raise SystemExit(f"{file}: not a tedi-weights eval report (missing {e})")
        if not match:
            raise SystemExit(f"{file}: no schedule H={want[0]} {want[1]}x{want[2]} with eta {want_eta[0]} at levels 1-{want_eta[1]}")
        seeds = match[0].get("seeds")
        if not seeds:
            raise SystemExit(f"{file}: no per-seed figures; run eval with --seeds N")
        both = [s for s in seeds if s["min_500_block_ratio_to_data"] >= 0.5 and s["skating_ratio_to_data"] <= 2.0]
        hip = [s for s in both if s["root_height_min"] >= args.hip]
        cells = ", ".join(
            f"{s['min_500_block_ratio_to_data']:.2f} / {s['skating_ratio_to_data']:.2f} / {s['root_height_min']:.2f}"
            for s in seeds
        )
        support_cell, support_both, travel_cell = "-", "-", "-"
        if all("support_skating_ratio_to_data" in s for s in seeds):
            support = [s["support_skating_ratio_to_data"] for s in seeds]
            support_cell = f"{sum(support) / len(support):.2f} ({min(support):.2f}-{max(support):.2f})"
            n = sum(1 for s in seeds if s["min_500_block_ratio_to_data"] >= 0.5 and s["support_skating_ratio_to_data"] <= 2.0)
            support_both = f"{n} of {len(seeds)}"
        if all("root_speed_mps" in s for s in seeds):
            travel = sum(s["root_speed_mps"] for s in seeds) / len(seeds)
            travel_cell = f"{travel:.3f} ({report['data'].get('root_speed_mps', float('nan')):.3f})"
        print(f"| {path} | {cells} | {len(both)} of {len(seeds)} | {len(hip)} of {len(seeds)} | {support_cell} | {support_both} | {travel_cell} |")


if __name__ == "__main__":
    main()
