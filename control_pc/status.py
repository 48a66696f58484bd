"""``farm status``: a table of the running farm as the control PC sees it."""

from __future__ import annotations

import time

from control_pc.farm.cache import NodeStatus
from control_pc.farm.client import SensorFarm

HEADER = (f"{'finger':<8} {'address':<21} {'rate Hz':>7} {'age ms':>7} {'SSIM':>6}"
          f"  {'Fx N':>6} {'Fy N':>6} {'Fz N':>6}  state")


def format_row(s: NodeStatus) -> str:
    r = s.reading
    ssim = f"{r.ssim:6.3f}" if r is not None and r.ssim is not None else f"{'-':>6}"
    if r is None:
        forces = f"{'-':>6} {'-':>6} {'-':>6}"
    elif not r.has_predictions:
        forces = f"{'no model: no forces':>20}"
    else:
        fx, fy, fz = (r.predictions.get(k) for k in ("fx_n", "fy_n", "fz_n"))
        forces = " ".join(f"{v:6.2f}" if v is not None else f"{'-':>6}" for v in (fx, fy, fz))
    age = f"{s.age_ms:7.1f}" if s.age_ms is not None else f"{'-':>7}"
    state = "ok" if not s.stale else f"STALE: {s.reason}"
    return f"{s.finger:<8} {s.address:<21} {s.rate_hz:7.1f} {age} {ssim}  {forces}  {state}"


def format_table(statuses: list[NodeStatus]) -> str:
    lines = [HEADER] + [format_row(s) for s in statuses]
    if not statuses:
        lines.append("(no sensor nodes registered)")
    return "\n".join(lines)


def print_status(ns_host: str, ns_port: int, watch: bool = False, wait_s: float = 1.5,
                 serializer: str = "msgpack") -> int:
    with SensorFarm(ns_host, ns_port, serializer=serializer) as farm:
        if farm.ns_error:
            print(farm.ns_error)
            return 1
        time.sleep(wait_s)
        while True:
            table = format_table(farm.status())
            if not watch:
                print(f"name server {ns_host}:{ns_port}")
                print(table)
                return 0
            print("\033[2J\033[H" + f"name server {ns_host}:{ns_port}   (Ctrl-C to stop)\n" + table,
                  flush=True)
            time.sleep(0.5)
