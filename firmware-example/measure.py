#!/usr/bin/env python3
"""Measures the firmware: flash (.vector_table + .text + .rodata), static RAM (.data + .bss +
.uninit), the painted-stack high-water mark, and instructions per emitted frame counted
deterministically by QEMU (-icount shift=0: one instruction = 1 ns of virtual time, read with
the board's 25 MHz CMSDK timer, so one timer tick = 40 instructions).

    python3 firmware-example/measure.py [--frames 48] [--blocks 4,1]

Needs: rustup target thumbv7em-none-eabihf, qemu-system-arm. Standard library only.
"""
import argparse
import json
import os
import struct
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ELF = os.path.join(ROOT, "target", "thumbv7em-none-eabihf", "release", "tedi-firmware-example")
QEMU = ["qemu-system-arm", "-cpu", "cortex-m4", "-machine", "mps2-an386", "-nographic",
        "-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel"]
BUDGET = {"flash": 1 << 20, "ram": 192 << 10, "insn": 6_000_000}


def sections(path):
    """Section name -> size of an ELF32 little-endian file."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:4] != b"\x7fELF" or data[4] != 1:
        sys.exit(f"{path}: not an ELF32 file")
    shoff, = struct.unpack_from("<I", data, 0x20)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x2E)
    hdrs = [struct.unpack_from("<IIIIIIIIII", data, shoff + i * shentsize) for i in range(shnum)]
    strtab = hdrs[shstrndx]
    names = data[strtab[4]:strtab[4] + strtab[5]]
    out = {}
    for h in hdrs:
        name = names[h[0]:names.index(b"\0", h[0])].decode()
        out[name] = h[5]
    return out


def build(frames, block):
    env = dict(os.environ, TEDI_FW_FRAMES=str(frames), TEDI_FW_BLOCK=str(block))
    subprocess.run(["cargo", "build", "--release", "-p", "tedi-firmware-example", "--target",
                    "thumbv7em-none-eabihf"], cwd=ROOT, env=env, check=True)


def run_qemu():
    p = subprocess.run(QEMU + [ELF], cwd=ROOT, capture_output=True, text=True, timeout=600)
    if p.returncode != 0:
        sys.exit(f"QEMU exited with {p.returncode}:\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    for line in p.stdout.splitlines():
        if line.startswith('{"summary"'):
            return json.loads(line)["summary"]
    sys.exit("no summary line in the firmware output")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--blocks", default="4,1")
    a = ap.parse_args()
    for block in [int(b) for b in a.blocks.split(",")]:
        build(a.frames, block)
        s = sections(ELF)
        flash = sum(s.get(k, 0) for k in (".vector_table", ".text", ".rodata")) + s.get(".data", 0)
        ram = sum(s.get(k, 0) for k in (".data", ".bss", ".uninit"))
        r = run_qemu()
        insn = r["timer_ticks"] * 40 / r["frames"]
        peak = r["max_frame_timer_ticks"] * 40
        print(f"B = {block} ({r['frames']} frames, {r['ticks']} servo ticks, {r['saturations']} saturations):")
        print(f"  flash {flash} bytes = {flash / 1024:.1f} KiB (.text {s.get('.text', 0)}, .rodata {s.get('.rodata', 0)}); "
              f"budget 1024 KiB: {'OK' if flash <= BUDGET['flash'] else 'OVER'}")
        print(f"  static RAM {ram} bytes = {ram / 1024:.1f} KiB (arena {r['arena_bytes']}); stack high-water "
              f"{r['stack_bytes']} bytes; total {(ram + r['stack_bytes']) / 1024:.1f} KiB; budget 192 KiB: "
              f"{'OK' if ram + r['stack_bytes'] <= BUDGET['ram'] else 'OVER'}")
        verdict = "OK" if insn <= BUDGET["insn"] else "OVER by %.1fx" % (insn / BUDGET["insn"])
        print(f"  instructions per emitted frame {insn / 1e6:.2f} M (worst frame {peak / 1e6:.2f} M, the pass of its block); "
              f"budget 6 M: {verdict}")
        for mhz in (168, 180, 480):
            print(f"  at {mhz} MHz, one instruction per cycle: {mhz * 1e6 / insn:.1f} frames/s "
                  f"({'real time' if mhz * 1e6 / insn >= 30 else 'below 30 fps'})")


if __name__ == "__main__":
    main()
