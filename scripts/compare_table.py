#!/usr/bin/env python3
"""The main table of BENCHMARKS.md from a `tedi-weights compare` report.json.

    python3 scripts/compare_table.py benchmarks/compare/report.json
"""
import json
import sys

d = json.load(open(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/compare/report.json"))
seed, frames = d["seed"], d["frames"]
seeds = next((v["alive"]["seeds"] for v in d["variants"] if v.get("alive")), [])
further = f"seeds {seeds[0]}-{seeds[-1]}" if seeds else "further seeds"
alive_frames = next((v["alive"]["frames"] for v in d["variants"] if v.get("alive")), 0)
print(f"| variant | lowest 500-frame block / data (seed {seed}, {frames:,} frames) | {further} ({alive_frames:,} frames): collapsed / at least 0.5, median | foot skating x data: network / root locked | diversity m | Fréchet | seam / elsewhere jerk: mean, peak | passes per frame | conv MACs per frame | longest wait for a frame, ms |")
print("|---|---|---|---|---|---|---|---|---|---|")
for v in d["variants"]:
    a = v.get("alive")
    alive = "-"
    if a:
        lows = sorted(a["lowest_block_ratio"])
        n = len(lows)
        med = lows[n // 2] if n % 2 else 0.5 * (lows[n // 2 - 1] + lows[n // 2])
        alive = f"{a['collapsed']} / {a['alive']} of {n}, {med:.2f}"
    s = v["seam_jerk"]
    print(
        f"| {v['name']} | {v['min_500_block_ratio_to_data']:.2f} | {alive} | "
        f"{v['skating_ratio_to_data']:.2f}x / {v['skating_locked_ratio_to_data']:.2f}x | {v['diversity_m']:.3f} | "
        f"{v['frechet']:.2f} | {s['seam_mean'] / max(s['elsewhere_mean'], 1e-12):.2f}, "
        f"{s['seam_peak'] / max(s['elsewhere_peak'], 1e-12):.2f} | {v['passes_per_frame']:.3f} | "
        f"{v['conv_macs_per_frame'] / 1e6:.2f} M | {v['max_frame_gap_ms']:.1f} |"
    )
data = d["data"]
print(
    f"| validation data (mean running variance {data['mean_running_variance']:.2e} m²) | - | - | "
    f"1x ({data['skating_mps']:.3f} m/s) / {data['skating_locked_mps'] / data['skating_mps']:.2f}x | - | - | - | - | - | - |"
)
