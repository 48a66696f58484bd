"""Round trip of the control-loop call through Pyro5, per serializer, on 127.0.0.1.

Starts a name server and one real sensor node (replaying 1280x720 frames), then times, for each
serializer: ``read()`` (the control loop's call: plain floats), ``image("processed")`` (240x135
bytes) and ``image("raw")`` (1280x720x3 bytes).

Run::

    .venv/bin/python benchmarks/bench_serializers.py [--calls 2000]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import Pyro5.api
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _fixtures import camera_recording  # noqa: E402

from control_pc.launcher import LocalFarm, free_port  # noqa: E402
from microtac_farm.node import wire  # noqa: E402
from microtac_farm.node.sensor import image_from_payload  # noqa: E402


def rtt(fn, n: int) -> np.ndarray:
    for _ in range(min(50, n)):
        fn()
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t0) * 1e3
    return out


def _fmt(ms) -> str:
    return "n/a" if ms is None else f"{np.percentile(ms, 50):.3f} / {np.percentile(ms, 99):.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=2000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rec = camera_recording(Path(tmp) / "rec", 30)
        ns_port, port = free_port(), free_port()
        cfg = Path(tmp) / "index.yaml"
        cfg.write_text(yaml.safe_dump({
            "finger": "index",
            "source": {"type": "replay", "path": str(rec), "rate_hz": 60.0},
            "processing": {"bbox": [160, 0, 1120, 540]},
            "reference": str(rec / "processed_images" / "image_0.png"),
            "node": {"port": port, "name_server": {"port": ns_port}},
        }))
        with LocalFarm(ns_port=ns_port, log_dir=Path(tmp) / "logs") as local:
            local.start_name_server()
            local.start_node(str(cfg), port=port, finger="index")
            uri = f"PYRO:microtac.sensor.index@127.0.0.1:{port}"
            time.sleep(1.0)
            print(f"one node on 127.0.0.1, {args.calls} calls each; round trip in ms (p50 / p99)")
            print(f"{'serializer':<10} {'read()':>16} {'image processed':>18} {'image raw 1280x720':>20}")
            for ser in wire.SERIALIZERS:
                with Pyro5.api.Proxy(uri) as proxy:
                    proxy._pyroSerializer = ser
                    proxy._pyroTimeout = 5
                    r = rtt(proxy.read, args.calls)
                    if ser == "json":  # json cannot carry bytes at all
                        p = raw = None
                    else:
                        p = rtt(lambda pr=proxy: image_from_payload(pr.image("processed")), args.calls // 4)
                        raw = rtt(lambda pr=proxy: image_from_payload(pr.image("raw")), 50)

                    print(f"{ser:<10} {_fmt(r):>16} {_fmt(p):>18} {_fmt(raw):>20}")


if __name__ == "__main__":
    main()
