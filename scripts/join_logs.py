#!/usr/bin/env python3
"""Joins two training logs (log.csv) into one: the first run's rows, then the second's with
their step and seconds columns counted on from the first run's last row. For a model trained in
two stages (from scratch, then fine-tuned with --init), so its log and loss plot cover both.

    scripts/join_logs.py FIRST/log.csv SECOND/log.csv > joined.csv
"""
import sys


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: join_logs.py FIRST.csv SECOND.csv > JOINED.csv")
    first = open(sys.argv[1]).read().splitlines()
    second = open(sys.argv[2]).read().splitlines()
    if not first or not second or first[0] != second[0]:
        sys.exit("the two logs must be non-empty and have the same header")
    header = first[0].split(",")
    if header[0] != "step" or header[-1] != "seconds":
        sys.exit(f"expected a log whose first column is step and last is seconds, got {first[0]}")
    if len(first) < 2:
        sys.exit(f"{sys.argv[1]} has no rows")
    last = first[-1].split(",")
    step0, secs0 = int(last[0]), float(last[-1])
    out = list(first)
    for line in second[1:]:
        f = line.split(",")
        f[0] = str(int(f[0]) + step0)
        f[-1] = f"{float(f[-1]) + secs0:.1f}"
        out.append(",".join(f))
    sys.stdout.write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
