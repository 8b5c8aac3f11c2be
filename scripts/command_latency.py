#!/usr/bin/env python3
"""Live-command latency, measured: frames from a command to its visible effect, at B = 1 and
B = 4, for commands issued at several frames (so at every position inside a block).

For each block size and each issue frame F (seed 1, virtual full-body-16 servos):

- look (yaw 30): `from` (the answer's first guided frame), the first frame whose head yaw
  (twist about y) is nearer the target than at F by a tenth of the way ("moves"), and the first
  within 1 degree of it ("reached"); the same of the head_pan servo's commanded angle
  (`servos.csv`, 50 Hz ticks counted in frames, rounded up: a servo moving away at F must
  first brake within its acceleration limit);
- track (a point 20 m away sweeping at 60 deg/s for 1.5 s, a line a frame): how many frames
  the head yaw lags the target (its mean shortfall over the last second, over 2 degrees a
  frame);
- joints guide (rForeArm y 70): the first frame within 1 degree;
- path (1 m ahead): the first frame the root moves along it (the answer's `from`);
- rest: the first held frame;
- home: the first servo tick with every servo at home (`servos.csv`), in frames.

    python3 scripts/command_latency.py [--out out/command-latency] [--tedi-sim PATH]

Prints a Markdown table of min / median / max over the issue frames. Needs a release build
of tedi-sim. Standard library only.
"""
import argparse
import csv
import json
import math
import os
import statistics
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ISSUE_FRAMES = [40, 41, 42, 43, 60, 61, 62, 63]
# servos.csv's first rows are the soft start: the rig's update_hz ticks (full-body-16: 50) at
# home before the stream's first frame plays.
SOFT_START_TICKS = 50


def run(exe, out, block, script, frames, may_refuse=False):
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "script.jsonl")
    with open(path, "w") as f:
        f.write(script)
    args = [exe, "stream", out, "--frames", str(frames), "--block", str(block), "--rig", "full-body-16",
            "--servo", "sim", "--commands", path, "--gif-seconds", "1"]
    p = subprocess.run(args, capture_output=True, text=True)
    if p.returncode != 0 and may_refuse:
        return [{"error": p.stderr}], []
    if p.returncode != 0:
        sys.exit(f"{' '.join(args)}:\n{p.stderr}")
    answers = [json.loads(l) for l in p.stdout.splitlines() if l.startswith("{")]
    with open(os.path.join(out, "stream.jsonl")) as f:
        lines = [json.loads(l) for l in f]
    return answers, lines


def servo_column(out, name):
    with open(os.path.join(out, "servos.csv")) as fh:
        rows_csv = list(csv.reader(fh))
    k = rows_csv[0].index(name)
    return [float(r[k]) for r in rows_csv[1 + SOFT_START_TICKS:]]


def first(values, start, pred):
    return next((i for i in range(start, len(values)) if pred(values[i])), None)


def twist_y(q):
    w, _, y, _ = q
    return math.degrees(2 * math.atan2(y, w))


def wrap(a):
    return (a + 180) % 360 - 180


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "command-latency"))
    ap.add_argument("--tedi-sim", default=os.path.join(ROOT, "target", "release", "tedi-sim"))
    a = ap.parse_args()
    rows = {}
    for block in [1, 4]:
        m = {k: [] for k in ["look from", "look moves", "look reached", "look moves (servo)",
                             "look reached (servo)", "track lag", "joints reached", "path from", "rest held",
                             "home reached"]}
        for f in ISSUE_FRAMES:
            out = os.path.join(a.out, f"b{block}-f{f}")
            ans, lines = run(a.tedi_sim, out + "-look", block,
                             json.dumps({"frame": f, "cmd": "look", "yaw": 30, "hold": 60}) + "\n", f + 120)
            yaw = [twist_y(l["rotations"]["head"]) for l in lines]
            start_err = abs(wrap(yaw[f - 1] - 30))
            m["look from"].append(ans[0]["from"] - f)
            m["look moves"].append(first(yaw, f, lambda v: abs(wrap(v - 30)) < 0.9 * start_err) - f)
            m["look reached"].append(first(yaw, f, lambda v: abs(wrap(v - 30)) < 1.0) - f)
            pan = servo_column(out + "-look", "head_pan_commanded_deg")
            tick0 = math.ceil(f * 50 / 30)
            err0 = abs(pan[tick0 - 1] - 30)
            to_frames = lambda t: math.ceil(t * 30 / 50) - f
            m["look moves (servo)"].append(to_frames(first(pan, tick0, lambda v: abs(v - 30) < 0.9 * err0)))
            m["look reached (servo)"].append(to_frames(first(pan, tick0, lambda v: abs(v - 30) < 1.0)))
            sweep = [-45 + 2 * k for k in range(46)]
            script = "".join(json.dumps({"frame": f + k, "cmd": "track", "x": round(20 * math.sin(math.radians(d)), 4),
                                         "y": 1.6, "z": round(20 * math.cos(math.radians(d)), 4)}) + "\n"
                             for k, d in enumerate(sweep))
            # A tedi-sim without `track` refuses the script.
            ans, lines = run(a.tedi_sim, out + "-track", block, script, f + 60, may_refuse=True)
            if all("ok" in x for x in ans):
                yaw = [twist_y(l["rotations"]["head"]) for l in lines]
                lag = [(x["yaw"] - yaw[f + k]) / 2.0 for k, x in enumerate(ans) if k >= 15]
                m["track lag"].append(round(statistics.mean(lag), 1))
            else:
                m["track lag"].append(None)
            ans, lines = run(a.tedi_sim, out + "-joints", block, json.dumps(
                {"frame": f, "cmd": "guide", "joints": [{"joint": "rForeArm", "y": 70}], "hold": 60}) + "\n", f + 120)
            arm = [twist_y(l["rotations"]["rForeArm"]) for l in lines]
            m["joints reached"].append(next(i for i in range(f, len(arm)) if abs(wrap(arm[i] - 70)) < 1.0) - f)
            ans, _ = run(a.tedi_sim, out + "-path", block,
                         json.dumps({"frame": f, "cmd": "path", "points": [[0, 1]]}) + "\n", f + 80)
            m["path from"].append(ans[0]["from"] - f)
            ans, lines = run(a.tedi_sim, out + "-rest", block, json.dumps({"frame": f, "cmd": "rest"}) + "\n", f + 90)
            # Joints but the root (whose rotation carries the heading).
            pose = lambda l: {k: v for k, v in l["rotations"].items() if k != "hip"}
            held = next(i for i in range(f, len(lines) - 1) if all(pose(lines[j]) == pose(lines[i]) for j in range(i, len(lines))))
            m["rest held"].append(held - f)
            run(a.tedi_sim, out + "-home", block, json.dumps({"frame": f, "cmd": "home"}) + "\n", f + 150)
            with open(os.path.join(out + "-home", "servos.csv")) as fh:
                rows_csv = list(csv.reader(fh))[1 + SOFT_START_TICKS:]
            at_home = next(t for t in range(len(rows_csv)) if t * 30 / 50 >= f
                           and all(abs(float(v)) < 1e-9 for v in rows_csv[t][2::2]))
            m["home reached"].append(round(at_home * 30 / 50) - f)
        rows[block] = m
    print("`python3 scripts/command_latency.py`: frames (30 fps) from the frame a command is issued to its "
          f"effect, min / median / max over issue frames {ISSUE_FRAMES} (seed 1, full-body-16 virtual servos)\n")
    print("| effect | B = 1 | B = 4 |")
    print("|---|---|---|")
    for k in rows[1]:
        cell = lambda v: "-" if None in v else f"{min(v)} / {statistics.median(v):g} / {max(v)}"
        print(f"| {k} | {cell(rows[1][k])} | {cell(rows[4][k])} |")


if __name__ == "__main__":
    main()
