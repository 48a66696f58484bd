"""What the SoftHand adapter sends at start-up, on the firmware-faithful emulator, and what that does
to the device's position limits.

Prints every frame the adapter sent, the parameter writes the emulated firmware saw, the working and
active limits, the active limits after a STORE_PARAMS, and the reference a SET_INPUTS(8000) then gets.

    python benchmarks/bench_softhand_startup.py                  # the adapter in this checkout
    python benchmarks/bench_softhand_startup.py --code OTHER_DIR # the adapter of another checkout
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def frames(raw: bytes) -> list[str]:
    out, i = [], 0
    while i < len(raw):
        if raw[i:i + 2] == b"::" and i + 3 < len(raw):
            n = raw[i + 3]
            out.append(raw[i:i + 4 + n].hex(" "))
            i += 4 + n
        else:
            out.append("unframed " + raw[i:].hex(" "))
            break
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--code", type=Path, default=ROOT, help="checkout whose control_pc is imported")
    args = p.parse_args()
    sys.path[:0] = [str(args.code), str(ROOT / "tests")]
    from softhand_emulator import CMD_SET_INPUTS, CMD_STORE_PARAMS, SoftHandEmulator

    from control_pc.hardware.base import HardwareError
    from control_pc.hardware.softhand import SoftHand, SoftHandConfig, encode_frame

    with SoftHandEmulator(limits_ticks=(0, 16000), position_ticks=1200) as emu:
        start = time.monotonic()
        try:
            SoftHand(SoftHandConfig(port=emu.port)).close()
            outcome = "started"
        except HardwareError as exc:
            outcome = f"failed: {exc}"
        took_ms = (time.monotonic() - start) * 1000
        time.sleep(0.1)
        sent = bytes(emu.raw_received)
        print(f"start-up {outcome} ({took_ms:.0f} ms)")
        print(f"bytes sent: {len(sent)} (start-up, then close()'s ACTIVATE 0 where it started)")
        for frame in frames(sent):
            print("   ", frame)
        print("parameter writes:", emu.param_writes)
        print("working limits (ticks):", tuple(v >> emu.resolution for v in emu.working_limits_raw))
        print("active limits (ticks):", emu.limits_ticks)
        fd = os.open(emu.port, os.O_RDWR | os.O_NOCTTY)
        try:
            os.write(fd, encode_frame(emu.device_id, CMD_STORE_PARAMS))
            time.sleep(0.1)
            print("active limits after STORE_PARAMS (ticks):", emu.limits_ticks)
            emu.active = True
            os.write(fd, encode_frame(emu.device_id, CMD_SET_INPUTS, struct.pack(">hh", 8000, 0)))
            time.sleep(0.1)
            print("reference after SET_INPUTS(8000) (ticks):", emu.reference_ticks)
        finally:
            os.close(fd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
