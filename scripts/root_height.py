#!/usr/bin/env python3
"""Root (hip) height scan of BVH files (by default as `tedi-weights sample` writes them: metres,
30 fps).

    scripts/root_height.py out/a.bvh [more.bvh ...]
    scripts/root_height.py --scale 0.01 --step 4 ../shared/data/cmu-dance/*/*.bvh

Prints per file the lowest hip height and its frame, how many frames are below 0.3 m and the
largest frame-to-frame vertical hip speed, then the same over all files with the 99.9th
percentile of the speed. `--scale` converts the file's units to metres and `--step` keeps every
Nth frame (the CMU files are centimetres at 120 fps, so 0.01 and 4 give metres at 30 fps). The
second command measures the data: lowest 0.24 m, 0.24% of frames below 0.3 m, 99.9% of vertical
speeds under 1.65 m/s.
"""
import argparse


def heights(path, scale, step):
    lines = open(path).read().split("\n")
    start = next(k for k, l in enumerate(lines) if l.strip().startswith("Frame Time"))
    channels = next(l for l in lines[:start] if "CHANNELS" in l).split()[2:]
    y = channels.index("Yposition")
    return [float(l.split()[y]) * scale for l in lines[start + 1 :] if l.strip()][::step]


def report(name, hs, speeds, with_frame=True):
    low = min(range(len(hs)), key=hs.__getitem__)
    below = sum(h < 0.3 for h in hs)
    # A frame index into several files joined end to end would name no frame of any of them.
    at = f" at frame {low}" if with_frame else ""
    print(f"{name}: lowest hip {hs[low]:.2f} m{at}, {below} frames below 0.3 m "
          f"({100 * below / len(hs):.2f}%), max |vy| {max(speeds, default=0.0):.1f} m/s")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="root height scan of BVH files")
    ap.add_argument("files", nargs="+")
    ap.add_argument("--scale", type=float, default=1.0, help="file units to metres")
    ap.add_argument("--step", type=int, default=1, help="keep every Nth frame (to reach 30 fps)")
    a = ap.parse_args()
    all_h, all_v = [], []
    for p in a.files:
        hs = heights(p, a.scale, a.step)
        vs = [abs(q - r) * 30 for r, q in zip(hs, hs[1:])]
        report(p, hs, vs)
        all_h += hs
        all_v += vs
    if len(a.files) > 1:
        report("all files", all_h, all_v, with_frame=False)
        all_v.sort()
        print(f"99.9% of vertical speeds under {all_v[int(len(all_v) * 0.999)]:.2f} m/s")
