"""farm bench's measuring parts: the /proc readers and the RPC comparison's payloads."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from control_pc.bench import bench_rpc, cpu_s, maps_torch, rss_mb


def _busy(seconds: float) -> None:
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


def test_cpu_time_of_the_process_and_of_one_thread_grows_with_work_done():
    import threading

    before, tid = cpu_s(os.getpid()), threading.get_native_id()
    thread_before = cpu_s(os.getpid(), tid)
    _busy(0.3)
    assert cpu_s(os.getpid()) - before >= 0.2
    assert cpu_s(os.getpid(), tid) - thread_before >= 0.2
    assert 5 < rss_mb(os.getpid()) < 10_000


@pytest.mark.slow
def test_torch_is_seen_mapped_in_a_process_that_imported_it_and_not_in_one_that_did_not():
    pytest.importorskip("torch")
    for code, expected in (("import numpy", False), ("import torch", True)):
        proc = subprocess.Popen([sys.executable, "-c", f"{code}; print('ok', flush=True); input()"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "ok"
            assert maps_torch(proc.pid) is expected
        finally:
            proc.kill()
            proc.wait(10)


@pytest.mark.slow
def test_pyro5_and_zeromq_carry_the_same_reading_and_each_cost_is_reported():
    pytest.importorskip("zmq")
    out = bench_rpc(n=50)
    assert out["calls"] == 50 and out["payload_bytes"] > 100
    for name in ("Pyro5 + msgpack", "ZeroMQ REQ/REP + msgpack"):
        assert out[name]["round_trip_us"]["n"] == 50
        assert out[name]["client_cpu_us"] > 0 and out[name]["server_cpu_us"] >= 0
