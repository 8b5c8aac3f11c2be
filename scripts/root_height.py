#!/usr/bin/env python3
"""Root (hip) height scan of BVH files written by `tedi-weights sample` (metres, 30 fps).

    scripts/root_height.py out/a.bvh [more.bvh ...]

Prints the lowest hip height and its frame, how many frames are below 0.3 m and the largest
frame-to-frame vertical hip speed. The cmu-dance data, resampled to 30 fps, never goes below
0.24 m, is below 0.3 m in 0.24% of frames, and 99.9% of its vertical speeds are under 1.65 m/s.
"""
import sys


def scan(path):
    lines = open(path).read().split("\n")
    start = next(k for k, l in enumerate(lines) if l.strip().startswith("Frame Time"))
    channels = next(l for l in lines[:start] if "CHANNELS" in l).split()[2:]
    y = channels.index("Yposition")
    heights = [float(l.split()[y]) for l in lines[start + 1 :] if l.strip()]
    speeds = [abs(b - a) * 30 for a, b in zip(heights, heights[1:])]
    low = min(range(len(heights)), key=heights.__getitem__)
    return heights[low], low, sum(h < 0.3 for h in heights), max(speeds, default=0.0)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for p in sys.argv[1:]:
        h, at, below, vy = scan(p)
        print(f"{p}: lowest hip {h:.2f} m at frame {at}, {below} frames below 0.3 m, max |vy| {vy:.1f} m/s")
