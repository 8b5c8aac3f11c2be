#!/usr/bin/env python3
"""Writes a copy of a safetensors checkpoint whose output conv (`output.weight`, [out, in, 3])
becomes a k = 1 conv ([out, in, 1]) holding the sum of the three taps (the same output for a
signal constant over the taps); every other tensor is copied byte for byte.

    python3 research/output-conv-k1/init_k1.py models/default/ema.safetensors OUT.safetensors
"""
import json
import struct
import sys

src, dst = sys.argv[1], sys.argv[2]
with open(src, "rb") as f:
    data = f.read()
n, = struct.unpack_from("<Q", data, 0)
header = json.loads(data[8:8 + n])
body = data[8 + n:]
out, blobs, at = {}, [], 0
for name in sorted(k for k in header if k != "__metadata__"):
    t = header[name]
    a, b = t["data_offsets"]
    raw = body[a:b]
    shape = t["shape"]
    if name == "output.weight":
        if t["dtype"] != "F32" or len(shape) != 3 or shape[2] != 3:
            sys.exit(f"{src}: output.weight is {t['dtype']} {shape}, not F32 [out, in, 3]")
        vals = struct.unpack(f"<{len(raw) // 4}f", raw)
        vals = [vals[3 * i] + vals[3 * i + 1] + vals[3 * i + 2] for i in range(len(vals) // 3)]
        raw = struct.pack(f"<{len(vals)}f", *vals)
        shape = shape[:2] + [1]
    out[name] = {"dtype": t["dtype"], "shape": shape, "data_offsets": [at, at + len(raw)]}
    blobs.append(raw)
    at += len(raw)
if "__metadata__" in header:
    out["__metadata__"] = header["__metadata__"]
text = json.dumps(out, separators=(",", ":")).encode()
text += b" " * (-len(text) % 8)
with open(dst, "wb") as f:
    f.write(struct.pack("<Q", len(text)) + text + b"".join(blobs))
print(f"{dst}: output.weight -> k = 1 (sum of taps), {len(out) - 1} tensors")
