"""How fast the control PC notices a sensor node dying, and how fast it has it back.

Five real nodes (replaying the committed or shared frames at 60 Hz) and a name server on 127.0.0.1;
each round SIGKILLs one node, times until the farm reports it stale, restarts it, and times until
fresh readings flow again.

Run::

    .venv/bin/python benchmarks/bench_failover.py [--rounds 10]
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
from control_pc.launcher import LocalFarm, free_port
from microtac_farm import FINGERS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=10)
    args = ap.parse_args()
    configs = load_farm_configs(default_configs_dir())
    ns_port = free_port()
    stale_ms, back_ms = [], []
    with tempfile.TemporaryDirectory() as tmp, LocalFarm(ns_port=ns_port, log_dir=Path(tmp)) as local:
        local.start_name_server()
        for finger, (path, _cfg) in configs.items():
            local.start_node(str(path), port=free_port(), finger=finger, wait=False)
        with SensorFarm("127.0.0.1", ns_port, stale_after_s=0.1) as farm:
            assert farm.wait_for(FINGERS, timeout_s=30)
            for k in range(args.rounds):
                finger = FINGERS[k % len(FINGERS)]
                t0 = time.monotonic()
                local.nodes[finger].send_signal(signal.SIGKILL)
                while not farm.cache.status(finger).stale:
                    time.sleep(0.0005)
                stale_ms.append((time.monotonic() - t0) * 1e3)
                local.nodes[finger].wait(10)
                t1 = time.monotonic()
                local.restart_node(finger, wait=False)
                assert farm.wait_for([finger], timeout_s=30)
                back_ms.append((time.monotonic() - t1) * 1e3)
    s, b = np.asarray(stale_ms), np.asarray(back_ms)
    print(f"{args.rounds} SIGKILLs of a node among five at 60 Hz")
    print(f"kill -> reported stale: p50 {np.percentile(s, 50):.1f} ms, max {s.max():.1f} ms")
    print(f"restart -> fresh again (process start included): p50 {np.percentile(b, 50):.0f} ms, "
          f"max {b.max():.0f} ms")


if __name__ == "__main__":
    main()
