"""``farm hand``: identify the SoftHand on a serial port, and write its position limits when asked.

Examples::

    farm hand /dev/ttyUSB0                                   # info, limits, position, current; writes nothing
    farm hand /dev/ttyUSB0 --set-limits 0 16000 --store      # WRITE the limits and store them
"""

from __future__ import annotations

import argparse
import json

from microtac_farm.common.errors import ConfigError


def register(sub) -> None:
    h = sub.add_parser("hand", help="identify the SoftHand on a serial port (info, limits, position, "
                                    "current); --set-limits writes the position limits")
    h.add_argument("port", help="serial port, e.g. /dev/ttyUSB0")
    h.add_argument("--id", type=int, default=1, help="device id (default 1)")
    h.add_argument("--set-limits", nargs=2, type=int, metavar=("LOWER", "UPPER"),
                   help="WRITE the position limits (ticks) to the device")
    h.add_argument("--store", action="store_true",
                   help="with --set-limits: STORE_PARAMS, so the limits take effect and survive power-off")
    h.add_argument("--json", action="store_true", help="print one JSON object")
    h.set_defaults(func=cmd_hand)


def cmd_hand(args: argparse.Namespace) -> int:
    from control_pc.hardware.softhand import SoftHand, SoftHandConfig

    if args.store and not args.set_limits:
        raise ConfigError("farm hand: --store only goes with --set-limits LOWER UPPER")
    limits = tuple(args.set_limits) if args.set_limits else None
    if limits is not None and not limits[0] < limits[1]:
        raise ConfigError(f"farm hand: --set-limits {limits[0]} {limits[1]}: LOWER must be below UPPER")
    try:
        # with --set-limits the named limits stand in for a table whose stored limits are broken
        config = SoftHandConfig(port=args.port, device_id=args.id, limits_ticks=limits)
    except ValueError as exc:
        raise ConfigError(f"farm hand: {exc}") from exc
    hand = SoftHand(config)
    try:
        report = hand.describe()
        if limits is not None:
            report["write"] = hand.write_position_limits(limits[0], limits[1], store=args.store)
            report["limits_ticks"] = list(hand.limits_ticks)
    finally:
        hand.close(deactivate=False)  # leave the motor as it was found
    if args.json:
        print(json.dumps(report, sort_keys=True))
        return 0
    for key, value in report.items():
        if key == "info":
            continue
        if key == "write":
            state = ("stored: active now" if value["stored"]
                     else "NOT stored: active only after STORE_PARAMS (--store)")
            print(f"wrote parameter {value['parameter']} {value['name']!r} = {value['written']} ({state}); "
                  f"was {value['before']}, device now clamps to {value['active_limits_ticks']}")
            continue
        print(f"{key}: {value}")
    return 0
