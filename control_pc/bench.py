"""``farm bench``: where the time goes, in one run, side by side.

1. **Stages**: the CPU time one frame costs in each stage of a sensor node (capture from a replay or
   the live twin, process, SSIM, predict), in this process, against the frame period at the camera
   rate (its limit).
2. **Nodes**: one replay node and one live-twin node started as processes, as a user starts them:
   start to first reading, resident memory, CPU per delivered frame, and whether torch is mapped.
3. **Farm and loop**: the embedded default (name server, world service, five live-twin nodes, the
   farm client) with a control loop holding the mock hand: each finger's delivered rate and the age
   of the readings the loop uses, the loop's period and jitter, ticks held on stale readings, and
   the CPU share of every process (and of the loop's and pollers' threads).
4. **RPC**: a reading's round trip over Pyro5 (msgpack, as the farm polls) against raw ZeroMQ
   REQ/REP (pyzmq, the ``bench`` extra) carrying the same msgpack payload, with the CPU each costs.

CPU figures come from ``/proc/<pid>/stat`` and thread CPU clocks, so they hold on a loaded machine;
wall-clock figures (start-up, age, jitter) do not: ``load_avg`` in the results says how loaded it
was. Results go to ``outputs/bench/<timestamp>/bench.json`` and ``bench.txt`` (the printed table).

    farm bench                 # about a minute
    farm bench --duration 20   # a longer farm-and-loop phase
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from microtac_farm.common.errors import FarmError

REPO = Path(__file__).resolve().parents[1]
CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
FINGER = "index"


# -- /proc ----------------------------------------------------------------------------------------


def cpu_s(pid: int, tid: Optional[int] = None) -> float:
    """User + system CPU seconds of a process (or one of its threads) so far."""
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    with open(path) as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def maps_torch(pid: int) -> bool:
    """True when the process has any of torch's files mapped (a Python ``import torch`` maps them)."""
    with open(f"/proc/{pid}/maps") as fh:
        return any("/torch/" in line or "libtorch" in line for line in fh)


def _stats(values, scale: float = 1.0) -> dict:
    arr = np.asarray([v for v in values if v is not None], dtype=float) * scale
    if arr.size == 0:
        return {"n": 0}
    return {"n": int(arr.size), "mean": float(arr.mean()), "p50": float(np.percentile(arr, 50)),
            "p99": float(np.percentile(arr, 99)), "max": float(arr.max())}


def _cpu_per_call_ms(fn: Callable[[], object], n: int) -> float:
    """CPU of this process per call (all threads: a source's reader thread counts)."""
    fn()
    t0 = time.process_time()
    for _ in range(n):
        fn()
    return (time.process_time() - t0) / n * 1e3


# -- 1. stages ------------------------------------------------------------------------------------


def bench_stages(n: int = 200) -> dict:
    """CPU ms per frame of each node stage, for the shipped ``index`` configs (replay and live)."""
    from microtac_farm.common.recordings import load_frame, read_recording
    from microtac_farm.node.config import load_sensor_config
    from microtac_farm.node.daemon import set_opencv_threads
    from microtac_farm.node.model.predictor import load_predictor
    from microtac_farm.node.processing import SSIMReference, process_frame
    from microtac_farm.node.sources.replay import ReplaySource
    from microtac_farm.sim.twin.live import make_renderer

    replay_cfg = load_sensor_config(REPO / "configs" / "sensors" / f"{FINGER}.yaml")
    live_cfg = load_sensor_config(REPO / "configs" / "sensors" / "live" / f"{FINGER}.yaml")
    set_opencv_threads(live_cfg.node.opencv_threads)  # as a node runs them
    recording = read_recording(replay_cfg.source.path)
    paths = recording.images
    out: dict = {}
    i = iter(range(10**9))
    out["replay: decode one PNG (not kept)"] = _cpu_per_call_ms(
        lambda: load_frame(paths[next(i) % len(paths)]), n)
    with ReplaySource(FINGER, replay_cfg.source.path, rate_hz=5000.0) as src:
        last = [-1]

        def grab():
            last[0] = src.next_frame(last[0], timeout_s=1.0).index

        out["replay: serve a kept frame (preloaded)"] = _cpu_per_call_ms(grab, n)
        replay_frame = src.next_frame(-1, timeout_s=1.0).image
    renderer = make_renderer(FINGER, script="tap_shear", period_s=4.0, time_origin_s=0.0)
    t = iter(np.linspace(0.0, 4.0, n + 1))
    out["twin: render one 1280x720 frame"] = _cpu_per_call_ms(lambda: renderer.render(float(next(t))), n)
    twin_frame = renderer.render(1.5)
    out["process: recorded 240x135 -> 160x90"] = _cpu_per_call_ms(
        lambda: process_frame(replay_frame, replay_cfg.processing), n)
    out["process: 1280x720 -> 160x90"] = _cpu_per_call_ms(
        lambda: process_frame(twin_frame, live_cfg.processing), n)
    processed = process_frame(twin_frame, live_cfg.processing)
    ref = SSIMReference(process_frame(renderer.reference_frame(), live_cfg.processing))
    out["ssim vs reference (160x90)"] = _cpu_per_call_ms(lambda: ref.score(processed), n)
    predictor = load_predictor(live_cfg.model)
    out["predict: CNN on ONNX Runtime, 1 thread"] = _cpu_per_call_ms(lambda: predictor.predict(processed), n)
    renderer.close()
    return out


# -- 2. node processes ----------------------------------------------------------------------------


def _first_reading(uri: str, timeout_s: float) -> Optional[dict]:
    import Pyro5.api

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with Pyro5.api.Proxy(uri) as proxy:
                proxy._pyroTimeout = 2.0
                reading = proxy.read_next(-1, 1.0)
                if reading is not None:
                    return reading
        except Exception:  # noqa: BLE001 - not listening yet
            time.sleep(0.01)
    return None


def bench_node(local, config: Path, overrides: Optional[dict], settle_s: float) -> dict:
    """Start one node process; time to its first reading, then its memory and CPU per frame."""
    import Pyro5.api

    from control_pc.launcher import free_port

    port = free_port()
    uri = f"PYRO:microtac.sensor.{FINGER}@127.0.0.1:{port}"
    t0 = time.monotonic()
    proc = local.start_node(str(config), port=port, finger=FINGER, overrides=overrides, wait=False)
    reading = _first_reading(uri, timeout_s=120.0)
    first_s = time.monotonic() - t0
    cpu_first = cpu_s(proc.pid)
    with Pyro5.api.Proxy(uri) as proxy:
        proxy._pyroTimeout = 5.0
        index0, c0, w0 = proxy.read()["frame_index"], cpu_s(proc.pid), time.monotonic()
        time.sleep(settle_s)
        index1, c1, w1 = proxy.read()["frame_index"], cpu_s(proc.pid), time.monotonic()
    frames = max(1, index1 - index0)
    shown = config.relative_to(REPO) if config.is_relative_to(REPO) else config
    out = {"config": str(shown), "start_to_first_reading_s": first_s,
           "cpu_to_first_reading_s": cpu_first, "rss_mb": rss_mb(proc.pid),
           "cpu_per_frame_ms": (c1 - c0) / frames * 1e3, "frames_per_s": frames / (w1 - w0),
           "cpu_share_pct": (c1 - c0) / (w1 - w0) * 100, "torch_mapped": maps_torch(proc.pid),
           "has_predictions": bool(reading and reading.get("has_predictions"))}
    proc.terminate()
    proc.wait(10)
    return out


# -- 3. farm and loop -----------------------------------------------------------------------------


class HoldController:
    """Commands the hand where it is and the arm to rest: every tick makes the calls a grasp
    controller's tick makes (arm pose, hand position, hand command, arm velocity)."""

    def step(self, inputs):
        from control_pc.control.loop import Command

        return Command(hand_position_ticks=float(inputs.hand_position_ticks), arm_velocity=np.zeros(6))


def bench_farm_and_loop(folder: Path, duration_s: float, speed: float, shared_state: bool = True) -> dict:
    from control_pc.control.loop import ControlLoop, LoopConfig
    from control_pc.experiments.runner import _Embedded
    from control_pc.hardware.mock import MockArm, MockHand
    from microtac_farm import FINGERS

    emb = _Embedded(folder / "processes", "onnx", speed=speed)
    try:
        if not shared_state:  # each query its own world call (5 a tick), as the lock-step rig does
            emb.hand, emb.arm = MockHand(emb.world), MockArm(emb.world)
        emb.hand.activate()
        ages = {f: [] for f in FINGERS}
        compute_ms, stale = [], []

        def on_tick(record):
            compute_ms.append(record.compute_ms)
            stale.append(bool(record.stale))
            if record.inputs is not None:
                now = time.monotonic()
                for f, r in record.inputs.readings.items():
                    ages[f].append((now - r.capture_time_s) * speed)  # in simulated seconds

        config = LoopConfig(rate_hz=60.0 * speed, max_reading_age_s=0.1 / speed)
        loop = ControlLoop(emb.farm, emb.hand, emb.arm, HoldController(), config, on_tick=on_tick)
        time.sleep(1.0)  # the nodes' first frames, the pollers connected
        pids = {"name server": emb.local.ns.pid, "world": emb.local.world.pid,
                **{f"node {f}": p.pid for f, p in emb.local.nodes.items()}, "control PC": os.getpid()}
        loop.start()
        time.sleep(0.5)
        threads = {"control PC: loop thread": loop._thread.native_id,
                   **{f"control PC: poller {p.finger}": p.native_id for p in emb.farm._pollers.values()}}
        c0 = {k: cpu_s(p) for k, p in pids.items()}
        t0 = {k: cpu_s(os.getpid(), tid) for k, tid in threads.items()}
        idx0 = {s.finger: s.reading.frame_index if s.reading else 0 for s in emb.farm.status()}
        w0 = time.monotonic()
        n0 = len(compute_ms)
        time.sleep(duration_s)
        w1 = time.monotonic()
        c1 = {k: cpu_s(p) for k, p in pids.items()}
        t1 = {k: cpu_s(os.getpid(), tid) for k, tid in threads.items()}
        idx1 = {s.finger: s.reading.frame_index if s.reading else 0 for s in emb.farm.status()}
        timer = loop.timer.stats()
        ticks = len(compute_ms) - n0
        loop.stop()
        wall = w1 - w0
        share = {k: (c1[k] - c0[k]) / wall * 100 for k in pids}
        share.update({k: (t1[k] - t0[k]) / wall * 100 for k in threads})
        loop_key = "control PC: loop thread"
        loop_cpu_per_tick_ms = (t1[loop_key] - t0[loop_key]) / max(1, ticks) * 1e3
        return {
            "speed": speed, "duration_s": wall, "ticks": ticks,
            "world_calls_per_tick": 3 if shared_state else 5,
            "delivered_hz": {f: (idx1[f] - idx0[f]) / wall / speed for f in FINGERS},
            "reading_age_ms": {f: _stats(ages[f][n0:], 1e3) for f in FINGERS},
            "stale_tick_fraction": float(np.mean(stale[n0:])) if stale[n0:] else None,
            "loop": {**timer, "compute_ms": _stats(compute_ms[n0:]), "cpu_per_tick_ms": loop_cpu_per_tick_ms},
            "cpu_share_pct": share,
            "cpu_total_pct": sum(v for k, v in share.items() if k in pids),
        }
    finally:
        emb.close()


# -- 4. RPC ---------------------------------------------------------------------------------------

READING = {"finger": "index", "frame_index": 123456, "capture_time_s": 98765.4321, "ssim": 0.9731,
           "predictions": {"z_mm": 0.51, "alpha_deg": -1.2, "beta_deg": 2.3, "fx_n": 0.12, "fy_n": -0.34,
                           "fz_n": 2.71},
           "has_predictions": True, "node_time_s": 98765.4399, "problem": ""}

_RPC_SERVER = r'''
import json, sys, threading
import msgpack, Pyro5.api, zmq
reading = json.loads(sys.argv[1])

@Pyro5.api.expose
class Node:
    def read(self):
        return reading

daemon = Pyro5.api.Daemon(host="127.0.0.1")
uri = daemon.register(Node(), objectId="bench.reading")
ctx = zmq.Context()
sock = ctx.socket(zmq.REP)
port = sock.bind_to_random_port("tcp://127.0.0.1")
payload = msgpack.packb(reading)

def serve_zmq():
    while True:
        sock.recv()
        sock.send(msgpack.packb(reading))

threading.Thread(target=serve_zmq, daemon=True).start()
print(uri, port, len(payload), flush=True)
daemon.requestLoop()
'''


def bench_rpc(n: int = 2000) -> dict:
    try:
        import msgpack
        import zmq
    except ImportError as exc:
        return {"skipped": f"{exc.name} is not installed (pip install 'microtac-farm[bench]')"}
    import Pyro5.api

    server = subprocess.Popen([sys.executable, "-c", _RPC_SERVER, json.dumps(READING)],
                              stdout=subprocess.PIPE, text=True)
    try:
        uri, port, size = server.stdout.readline().split()
        out = {"payload_bytes": int(size), "calls": n}
        proxy = Pyro5.api.Proxy(uri)
        proxy._pyroSerializer = "msgpack"
        sock = zmq.Context.instance().socket(zmq.REQ)
        sock.connect(f"tcp://127.0.0.1:{port}")

        def zmq_read():
            sock.send(b"read")
            return msgpack.unpackb(sock.recv())

        for name, call in (("Pyro5 + msgpack", proxy.read), ("ZeroMQ REQ/REP + msgpack", zmq_read)):
            if call() != READING:
                raise FarmError(f"{name} did not carry the reading back unchanged")
            wall = []
            c_server, c_client = cpu_s(server.pid), time.thread_time()
            for _ in range(n):
                t = time.perf_counter()
                call()
                wall.append(time.perf_counter() - t)
            out[name] = {"client_cpu_us": (time.thread_time() - c_client) / n * 1e6,
                         "server_cpu_us": (cpu_s(server.pid) - c_server) / n * 1e6,
                         "round_trip_us": _stats(wall, 1e6)}
        proxy._pyroRelease()
        sock.close(0)
        return out
    finally:
        server.terminate()
        server.wait(10)


# -- report ---------------------------------------------------------------------------------------


def format_report(res: dict) -> str:
    limit = res["frame_period_ms"]
    lines = [f"farm bench  ({res['cores']} cores, load average {res['load_avg']:.1f}; CPU figures hold"
             " under load, wall-clock ones do not)", "",
             f"Stage (CPU per frame, this process)          ms    limit {limit:.1f} ms (1 frame at 60 Hz)"]
    for name, ms in res["stages"].items():
        lines.append(f"  {name:<42} {ms:6.2f}   {ms / limit * 100:5.1f} % of the limit")
    lines += ["", "Node process           first reading  CPU to it   RSS      CPU/frame  frames/s  torch"]
    for name, n in res["nodes"].items():
        lines.append(f"  {name:<20} {n['start_to_first_reading_s']:8.2f} s"
                     f"  {n['cpu_to_first_reading_s']:7.2f} s"
                     f"  {n['rss_mb']:5.0f} MB  {n['cpu_per_frame_ms']:7.2f} ms  {n['frames_per_s']:7.1f}"
                     f"   {'yes' if n['torch_mapped'] else 'no'}")
    f = res["farm"]
    lines += ["", f"Five live-twin nodes + world + loop at speed {f['speed']:g}, {f['duration_s']:.0f} s"
              f" ({f['ticks']} ticks, {f['world_calls_per_tick']} world calls a tick):",
              "  finger   delivered   reading age at use p50 / p99 (ms)"]
    for finger, hz in f["delivered_hz"].items():
        a = f["reading_age_ms"][finger]
        p50, p99 = a.get("p50", float("nan")), a.get("p99", float("nan"))
        lines.append(f"  {finger:<8} {hz:6.1f} Hz   {p50:6.1f} / {p99:6.1f}")
    lp = f["loop"]
    lines += [f"  loop: period p50 {lp.get('period_p50_ms', float('nan')):.1f} ms (target"
              f" {lp['period_target_ms']:.1f}), jitter p50 {lp.get('jitter_p50_ms', float('nan')):.1f} /"
              f" p99 {lp.get('jitter_p99_ms', float('nan')):.1f} ms, overruns {lp['overruns']},"
              f" ticks held on stale readings {f['stale_tick_fraction'] * 100:.1f} %",
              f"        a tick's own work: {lp['compute_ms'].get('p50', float('nan')):.1f} ms wall p50,"
              f" {lp['cpu_per_tick_ms']:.2f} ms CPU",
              "  CPU share (% of one core):"]
    for name, pct in f["cpu_share_pct"].items():
        lines.append(f"    {name:<28} {pct:6.1f} %")
    lines.append(f"    {'all processes':<28} {f['cpu_total_pct']:6.1f} %  (of {res['cores'] * 100} %)")
    r = res["rpc"]
    lines += ["", "RPC: one reading, same payload" + (f" ({r['payload_bytes']} bytes msgpack)"
                                                     if "payload_bytes" in r else "")]
    if "skipped" in r:
        lines.append(f"  skipped: {r['skipped']}")
    else:
        lines.append("  transport                   round trip p50 / p99     client CPU   server CPU")
        for name in ("Pyro5 + msgpack", "ZeroMQ REQ/REP + msgpack"):
            x = r[name]
            trip = x["round_trip_us"]
            lines.append(f"  {name:<26} {trip['p50']:7.0f} / {trip['p99']:6.0f} us"
                         f"   {x['client_cpu_us']:7.0f} us   {x['server_cpu_us']:7.0f} us")
    return "\n".join(lines)


def run_bench(out_root: str = "outputs", duration_s: float = 10.0, speed: float = 1.0,
              stage_frames: int = 200, shared_state: bool = True) -> int:
    from control_pc.launcher import LocalFarm, free_port
    from microtac_farm.common.runs import run_folder

    folder = run_folder(Path(out_root), "bench")
    res = {"cores": os.cpu_count(), "load_avg": os.getloadavg()[0], "frame_period_ms": 1e3 / 60.0}
    print("stages ...", file=sys.stderr, flush=True)
    res["stages"] = bench_stages(stage_frames)
    print("node processes ...", file=sys.stderr, flush=True)
    with LocalFarm(ns_port=free_port(), log_dir=folder / "processes" / "single") as local:
        local.start_name_server()
        res["nodes"] = {"replay (shipped)": bench_node(
            local, REPO / "configs" / "sensors" / f"{FINGER}.yaml", None, settle_s=3.0)}
        local.start_world(free_port())
        res["nodes"]["live twin (shipped)"] = bench_node(
            local, REPO / "configs" / "sensors" / "live" / f"{FINGER}.yaml",
            {"source.world.ns_port": local.ns_port}, settle_s=3.0)
    print("farm and loop ...", file=sys.stderr, flush=True)
    res["farm"] = bench_farm_and_loop(folder, duration_s, speed, shared_state)
    print("rpc ...", file=sys.stderr, flush=True)
    res["rpc"] = bench_rpc()
    text = format_report(res)
    print(text)
    (folder / "bench.json").write_text(json.dumps(res, indent=2) + "\n")
    (folder / "bench.txt").write_text(text + "\n")
    print(f"\nwritten: {folder / 'bench.json'}, {folder / 'bench.txt'}")
    return 0


def register(subparsers) -> None:
    b = subparsers.add_parser("bench", help="stage costs, node start-up and memory, farm rate and age, "
                                            "loop jitter, RPC vs ZeroMQ, CPU per process")
    b.add_argument("--duration", type=float, default=10.0, help="seconds of the farm-and-loop phase")
    b.add_argument("--speed", type=float, default=1.0, help="world and camera speed (1: real time)")
    b.add_argument("--frames", type=int, default=200, help="frames per stage measurement")
    b.add_argument("--out", default="outputs", help="results go to <out>/bench/<timestamp>/")
    b.add_argument("--world-call-per-query", action="store_true",
                   help="the mock hand and arm make a world call per query (5 a tick), for comparison")
    b.set_defaults(func=lambda a: run_bench(a.out, a.duration, a.speed, a.frames,
                                            not a.world_call_per_query))
