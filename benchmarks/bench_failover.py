"""How fast the control PC notices a sensor node dying, and how fast it has it back.

Five real nodes (replaying the committed or shared frames at 60 Hz) and a name server on 127.0.0.1;
each round SIGKILLs one node, times until the farm reports it stale, restarts it, and times until
fresh readings flow again. ``--supervised``: the launcher's supervisor restarts it (cold: a new
process, its start-up included); ``--standby``: a loaded standby takes over (the embedded default).

Run::

    .venv/bin/python benchmarks/bench_failover.py [--rounds 10] [--supervised | --standby]
"""

from __future__ import annotations

import argparse
import signal
import tempfile
import time
from pathlib import Path

import numpy as np

from control_pc.embedded import default_configs_dir, load_farm_configs
from control_pc.farm.client import SensorFarm
from control_pc.launcher import LocalFarm, RestartPolicy, free_port
from microtac_farm import FINGERS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=10)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--supervised", action="store_true", help="the supervisor restarts the node (cold)")
    mode.add_argument("--standby", action="store_true", help="a loaded standby takes over")
    args = ap.parse_args()
    policy = None
    if args.supervised or args.standby:  # every round a restart: no backoff, no limit in the way
        policy = RestartPolicy(max_restarts=args.rounds, backoff_first_s=0.01, backoff_max_s=0.01,
                               standby_nodes=args.standby)
    configs = load_farm_configs(default_configs_dir())
    ns_port = free_port()
    stale_ms, back_ms = [], []
    with tempfile.TemporaryDirectory() as tmp, LocalFarm(ns_port=ns_port, log_dir=Path(tmp),
                                                                 supervise=policy) as local:
        local.start_name_server()
        for finger, (path, _cfg) in configs.items():
            local.start_node(str(path), port=free_port(), finger=finger, wait=False)
        with SensorFarm("127.0.0.1", ns_port, stale_after_s=0.1) as farm:
            assert farm.wait_for(FINGERS, timeout_s=120)
            if args.standby:
                local.start_standbys()
            for k in range(args.rounds):
                if args.standby:  # each round's standby must have loaded (it waits on stdin)
                    time.sleep(1.0)
                    while not _standby_ready(Path(tmp), FINGERS[k % len(FINGERS)], k // len(FINGERS)):
                        time.sleep(0.1)
                finger = FINGERS[k % len(FINGERS)]
                victim = local.nodes[finger]  # the supervisor replaces local.nodes[finger]
                t0 = time.monotonic()
                victim.send_signal(signal.SIGKILL)
                while not farm.cache.status(finger).stale:
                    time.sleep(0.0005)
                stale_ms.append((time.monotonic() - t0) * 1e3)
                victim.wait(10)
                t1 = time.monotonic()
                if policy is None:
                    local.restart_node(finger, wait=False)
                else:
                    t1 = t0  # the supervisor's restart: from the SIGKILL on
                assert farm.wait_for([finger], timeout_s=120)
                back_ms.append((time.monotonic() - t1) * 1e3)
    s, b = np.asarray(stale_ms), np.asarray(back_ms)
    print(f"{args.rounds} SIGKILLs of a node among five at 60 Hz")
    print(f"kill -> reported stale: p50 {np.percentile(s, 50):.1f} ms, max {s.max():.1f} ms")
    what = ("SIGKILL -> fresh again, a standby taking over" if args.standby else
            "SIGKILL -> fresh again, the supervisor's restart (process start included)" if args.supervised
            else "restart -> fresh again (process start included)")
    print(f"{what}: p50 {np.percentile(b, 50):.0f} ms, max {b.max():.0f} ms")


def _standby_ready(log_dir: Path, finger: str, takeovers: int) -> bool:
    """The finger's standby has loaded: its log says so once more than it has taken over."""
    text = (log_dir / f"sensor-{finger}.log").read_text(errors="replace")
    return text.count("on standby") > takeovers


if __name__ == "__main__":
    main()
