#!/usr/bin/env python3
"""Joins two training logs (log.csv) into one: the first run's rows, then the second's with
their step and seconds columns counted on from the first run's last row. For a model trained in
two stages (from scratch, then fine-tuned with --init), so its log and loss plot cover both.

    scripts/join_logs.py FIRST/log.csv SECOND/log.csv > joined.csv
"""
import sys


def read_log(path):
    try:
        with open(path) as f:
            lines = f.read().splitlines()
    except OSError as e:
        sys.exit(f"cannot read {path}: {e.strerror}")
    if len(lines) < 2:
        sys.exit(f"{path}: a header and at least one row expected, found {len(lines)} lines")
    header = lines[0].split(",")
    if header[0] != "step" or header[-1] != "seconds":
        sys.exit(f"{path}: expected a log whose first column is step and last is seconds, got {lines[0]}")
    rows = []
    for n, line in enumerate(lines[1:], start=2):
        f = line.split(",")
        try:
            rows.append((int(f[0]), f[1:-1], float(f[-1])))
        except (ValueError, IndexError):
            sys.exit(f"{path}, line {n}: not a log row: {line!r}")
        if len(f) != len(header):
            sys.exit(f"{path}, line {n}: {len(f)} fields, the header has {len(header)}")
    return lines[0], rows


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: join_logs.py FIRST.csv SECOND.csv > JOINED.csv")
    (h1, first), (h2, second) = read_log(sys.argv[1]), read_log(sys.argv[2])
    if h1 != h2:
        sys.exit(f"the two logs have different columns:\n  {h1}\n  {h2}")
    step0, secs0 = first[-1][0], first[-1][2]
    out = [h1]
    out += [",".join([str(s), *mid, f"{t:.1f}"]) for s, mid, t in first]
    out += [",".join([str(s + step0), *mid, f"{t + secs0:.1f}"]) for s, mid, t in second]
    sys.stdout.write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
