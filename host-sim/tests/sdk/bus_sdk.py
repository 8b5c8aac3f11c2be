"""The vendors' own SDKs build the Sync Writes that `host-sim/tests/bus_sdk.rs` compares with
TEDi's bytes: ROBOTIS `dynamixel-sdk` (Protocol 2.0) and Feetech `feetech-servo-sdk`
(`scservo_sdk`, STS byte order). A port object records what the SDK would write to the serial
device.

Input (stdin, JSON): {"dynamixel": [packet, ...], "dynamixel_stuffed": [...], "feetech": [...]},
each packet {"address": A, "length": L, "items": [[id, value], ...]}. Output: one hex line per
packet in that order.

"dynamixel_stuffed" holds packets whose parameters contain FF FF FD. The Python SDK's
`txPacket` calls `addStuffing` but drops the stuffed packet it returns (the C and C++ SDKs send
it), so it would put the unstuffed bytes on the wire; for these the SDK's own `addStuffing`
result is what is sent. TEDi's goal and torque packets never need stuffing (IDs up to 253,
positions up to 4095), so they are compared with the SDK as it is.
"""
import json
import sys

import dynamixel_sdk as dxl
import scservo_sdk as scs


class RecordingPort:
    """What the SDKs' PortHandler offers a packet handler, writing into a list."""

    def __init__(self):
        self.is_using = False
        self.written = []

    def clearPort(self):
        pass

    def writePort(self, packet):
        self.written.append(bytes(packet))
        return len(packet)

    def setPacketTimeout(self, *_):
        pass

    def setPacketTimeoutMillis(self, *_):
        pass


def dxl_bytes(value, length):
    if length == 1:
        return [dxl.DXL_LOBYTE(value)]
    if length == 2:
        return [dxl.DXL_LOBYTE(value), dxl.DXL_HIBYTE(value)]
    return [
        dxl.DXL_LOBYTE(dxl.DXL_LOWORD(value)),
        dxl.DXL_HIBYTE(dxl.DXL_LOWORD(value)),
        dxl.DXL_LOBYTE(dxl.DXL_HIWORD(value)),
        dxl.DXL_HIBYTE(dxl.DXL_HIWORD(value)),
    ]


def scs_bytes(value, length):
    if length == 1:
        return [scs.SCS_LOBYTE(value)]
    return [scs.SCS_LOBYTE(value), scs.SCS_HIBYTE(value)]


class StuffingHandler(dxl.Protocol2PacketHandler):
    """The SDK's packet handler, sending what its own `addStuffing` returns."""

    def addStuffing(self, packet):
        stuffed = super().addStuffing(list(packet))
        packet[:] = stuffed
        return packet


def dynamixel(port, handler, packets):
    for p in packets:
        group = dxl.GroupSyncWrite(port, handler, p["address"], p["length"])
        for sid, value in p["items"]:
            assert group.addParam(sid, dxl_bytes(value, p["length"])), (sid, value)
        assert group.txPacket() == dxl.COMM_SUCCESS


def main():
    spec = json.load(sys.stdin)
    out = []
    port = RecordingPort()
    dynamixel(port, dxl.PacketHandler(2.0), spec["dynamixel"])
    dynamixel(port, StuffingHandler(), spec["dynamixel_stuffed"])
    out += port.written
    port = RecordingPort()
    handler = scs.PacketHandler(0)  # 0: the STS series' little-endian words
    for p in spec["feetech"]:
        group = scs.GroupSyncWrite(port, handler, p["address"], p["length"])
        for sid, value in p["items"]:
            assert group.addParam(sid, scs_bytes(value, p["length"])), (sid, value)
        assert group.txPacket() == scs.COMM_SUCCESS
    out += port.written
    for b in out:
        print(b.hex())


if __name__ == "__main__":
    main()
