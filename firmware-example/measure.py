#!/usr/bin/env python3
"""Measures the firmware: flash (.vector_table + .text + .rodata), static RAM (.data + .bss +
.uninit), the painted-stack high-water mark, and instructions per emitted frame counted
deterministically by QEMU (-icount shift=0: one instruction = 1 ns of virtual time, read with
the board's 25 MHz CMSDK timer, so one timer tick = 40 instructions).

    python3 firmware-example/measure.py [--frames 48] [--blocks 4,2,1] [--target-mhz 168,180,480]
                                        [--realtime-frames 150] [--no-realtime] [--blob PATH] [--style N]

`--blob PATH` embeds that blob instead of `models/default/model.tedi` (relative to the
workspace); `--style N` streams style N of the blob's table from the first frame (the styled pass: every
FiLM row moved by the style's offsets); the default streams "any".

Per block size it also runs the real-time firmware (`realtime`: servo ticks from the SysTick
interrupt, network passes in thread mode ahead of them) at each target clock and prints its
late ticks, worst lateness, slack and busy share.

Also runs the kernel self-test binary (`kernel-check`) for instructions per multiply-accumulate
of every conv and per value of every group-norm layer and of the sampler's posterior step,
fast path against the scalar reference, and estimates
cycles on a Cortex-M4 (QEMU counts instructions, not cycles; the assumptions are printed).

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
CHECK_ELF = os.path.join(ROOT, "target", "thumbv7em-none-eabihf", "release", "kernel-check")
REALTIME_ELF = os.path.join(ROOT, "target", "thumbv7em-none-eabihf", "release", "realtime")
QEMU = ["qemu-system-arm", "-cpu", "cortex-m4", "-machine", "mps2-an386", "-nographic",
        "-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel"]
BUDGET = {"flash": 1 << 20, "ram": 192 << 10}
# Instructions per emitted frame: B = 4 at 30 fps on a 180 MHz M4 with room for the servo loop;
# B = 1 at 30 fps on a 480 MHz M7-class part.
INSN_BUDGET = {4: 5_000_000, 1: 16_000_000}
# Cortex-M4 timing assumptions (ARM DDI 0439): LDR 2 cycles, 1 when pipelined after another
# load; LDM of n registers n + 1; LDRD 3; SMLAD 1; a taken branch 2-4 (3 here). The kernel's
# step (two LDR, one LDM of three words, six SMLAD) is 2 + 1 + 4 + 6 = 13 cycles per 12 MACs,
# its loop end (LDR, CMP, taken branch) 6 cycles per 16 steps: 1.115 cycles per MAC, for
# 0.766 instructions per MAC. Other code: 1.3 cycles per instruction (loads, branches).
KERNEL_CYCLES_PER_MAC = (13 * 16 + 6) / 192
KERNEL_INSN_PER_MAC = (9 * 16 + 3) / 192
OTHER_CPI = 1.3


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


STYLE = "0"
BLOB = ""


def build(frames, block, mhz=None):
    # No command polling (QEMU's UART needs tens of thousands of reads a frame to deliver a
    # byte; a real board reads its commands in the receive interrupt).
    env = dict(os.environ, TEDI_FW_FRAMES=str(frames), TEDI_FW_BLOCK=str(block), TEDI_FW_COMMANDS="0",
               TEDI_FW_STYLE=STYLE, TEDI_FW_BLOB=BLOB)
    env.pop("TEDI_FW_MHZ", None)
    if mhz is not None:
        env["TEDI_FW_MHZ"] = str(mhz)
    subprocess.run(["cargo", "build", "--release", "-p", "tedi-firmware-example", "--target",
                    "thumbv7em-none-eabihf"], cwd=ROOT, env=env, check=True)


def run_qemu(elf=ELF):
    p = subprocess.run(QEMU + [elf], cwd=ROOT, capture_output=True, text=True, timeout=600)
    if p.returncode != 0 and "emits" in p.stdout and elf == ELF:
        return None  # the blob has no schedule for this block size
    if p.returncode != 0:
        sys.exit(f"QEMU exited with {p.returncode}:\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    lines = [json.loads(l) for l in p.stdout.splitlines() if l.startswith("{")]
    for line in lines:
        if "summary" in line:
            return line["summary"] if elf == ELF else (line["summary"], [l for l in lines if "layer" in l])
    sys.exit("no summary line in the firmware output")


def realtime(frames, block, mhz):
    """The real-time firmware (servo ticks from SysTick, passes ahead of them) at a modelled
    clock: its summary line. QEMU runs with icount's default sleep=on: idle time passes in real
    time up to the next timer deadline (sleep=off warps QEMU 10's clocks inconsistently)."""
    build(frames, block, mhz)
    p = subprocess.run(QEMU + [REALTIME_ELF], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    for l in p.stdout.splitlines():
        if l.startswith('{"realtime"'):
            return json.loads(l)["realtime"]
    sys.exit(f"real-time firmware: no summary (exit {p.returncode}):\n{p.stdout[-2000:]}")


def kernel_table():
    """Per-layer instructions per MAC (convs) or per value (norms, the posterior step), fast and
    reference."""
    summary, layers = run_qemu(CHECK_ELF)
    print(f"kernel self-test on QEMU ({summary['kernels']} kernels): {summary['layers']} layers, "
          f"{summary['mismatches']} mismatching outputs, {summary['saturation_differences']} clamp-count differences")
    print("| layer | kind | MACs or values | fast insn | fast insn/unit | reference insn/unit | speed-up |")
    print("|---|---|---|---|---|---|---|")
    conv = [0, 0, 0]
    norm = [0, 0, 0]
    post = [0, 0, 0]
    for l in layers:
        ref, fast = (t * 40 for t in l["ticks"])
        unit = l["work"]
        acc = conv if l["kind"].startswith("conv") else post if l["kind"] == "posterior" else norm
        acc[0] += unit
        acc[1] += fast
        acc[2] += ref
        print(f"| {l['layer']} | {l['kind']} | {unit} | {fast} | {fast / unit:.3f} | {ref / unit:.3f} | {ref / max(fast, 1):.1f}x |")
    print(f"convs: {conv[0]} MACs per pass, {conv[1] / conv[0]:.3f} instructions per MAC "
          f"(reference {conv[2] / conv[0]:.3f}); norms: {norm[0]} values, {norm[1] / norm[0]:.1f} instructions "
          f"per value (reference {norm[2] / norm[0]:.1f}); the posterior step with its noise: {post[0]} values, "
          f"{post[1] / max(post[0], 1):.1f} instructions per value (reference {post[2] / max(post[0], 1):.1f})")
    return conv[0], summary["kernels"] != "portable"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--blocks", default="4,2,1")
    ap.add_argument("--target-mhz", default="168,180,480")
    ap.add_argument("--realtime-frames", type=int, default=150,
                    help="frames of each real-time run (long enough that the 16-tick queue cannot hide a deficit)")
    ap.add_argument("--no-realtime", dest="realtime", action="store_false",
                    help="skip the real-time firmware runs (one build and QEMU run per clock)")
    ap.add_argument("--style", type=int, default=0, help="stream this style of the blob (0: any)")
    ap.add_argument("--blob", default="", help="embed this blob (relative to the workspace)")
    a = ap.parse_args()
    global STYLE, BLOB
    STYLE, BLOB = str(a.style), a.blob
    mhz_list = [float(m) for m in a.target_mhz.split(",")]
    build(a.frames, 4)
    conv_macs, assembly = kernel_table()
    for block in [int(b) for b in a.blocks.split(",")]:
        build(a.frames, block)
        s = sections(ELF)
        flash = sum(s.get(k, 0) for k in (".vector_table", ".text", ".rodata")) + s.get(".data", 0)
        ram = sum(s.get(k, 0) for k in (".data", ".bss", ".uninit"))
        r = run_qemu()
        if r is None:
            print(f"B = {block}: the blob has no schedule emitting {block} frames per pass")
            continue
        insn = r["timer_ticks"] * 40 / r["frames"]
        peak = r["max_frame_timer_ticks"] * 40
        print(f"B = {block} ({r['frames']} frames, {r['ticks']} servo ticks, {r['saturations']} saturations):")
        print(f"  flash {flash} bytes = {flash / 1024:.1f} KiB (.text {s.get('.text', 0)}, .rodata {s.get('.rodata', 0)}); "
              f"budget 1024 KiB: {'OK' if flash <= BUDGET['flash'] else 'OVER'}")
        print(f"  static RAM {ram} bytes = {ram / 1024:.1f} KiB (arena {r['arena_bytes']}); stack high-water "
              f"{r['stack_bytes']} bytes; total {(ram + r['stack_bytes']) / 1024:.1f} KiB; budget 192 KiB: "
              f"{'OK' if ram + r['stack_bytes'] <= BUDGET['ram'] else 'OVER'}")
        budget = INSN_BUDGET.get(block)
        verdict = "" if budget is None else "; budget %.0f M: %s" % (
            budget / 1e6, "OK" if insn <= budget else "OVER by %.2fx" % (insn / budget))
        print(f"  instructions per emitted frame {insn / 1e6:.2f} M (worst frame {peak / 1e6:.2f} M, the pass of its block)"
              f"{verdict}")
        macs = conv_macs / block
        if assembly:
            kernel_insn = KERNEL_INSN_PER_MAC * macs
            cycles = macs * KERNEL_CYCLES_PER_MAC + max(insn - kernel_insn, 0) * OTHER_CPI
            print(f"  estimated Cortex-M4 cycles per frame {cycles / 1e6:.2f} M ({macs / 1e6:.2f} M conv MACs at "
                  f"{KERNEL_CYCLES_PER_MAC:.3f} cycles each, the other {(insn - kernel_insn) / 1e6:.2f} M instructions at {OTHER_CPI})")
        else:
            cycles = insn * OTHER_CPI
            print(f"  estimated Cortex-M4 cycles per frame {cycles / 1e6:.2f} M (portable kernels: every instruction at {OTHER_CPI})")
        for mhz in mhz_list:
            fps_insn = mhz * 1e6 / insn
            fps_cyc = mhz * 1e6 / cycles
            print(f"  at {mhz:.0f} MHz: {fps_insn:.1f} frames/s at one instruction per cycle, {fps_cyc:.1f} by the cycle "
                  f"estimate ({'real time' if fps_cyc >= 30 else 'below 30 fps'})")
        if a.realtime:
            for mhz in mhz_list:
                rt = realtime(a.realtime_frames, block, int(mhz))
                print(f"  real-time firmware at {mhz:.0f} MHz ({rt['frames']} frames, one instruction per cycle, "
                      f"{rt['ticks']} servo ticks at {rt['rate_hz']} Hz from SysTick): {rt['late_ticks']} interrupts found no "
                      f"tick ready (longest stall {rt['worst_late_us'] / 1000:.1f} ms), at least {rt['min_queued']} ticks "
                      f"queued at each interrupt, thread busy {rt['busy_permille'] / 10:.1f}% of the time")
    STYLE, BLOB = "0", ""
    build(a.frames, 4)

if __name__ == "__main__":
    main()
