"""Supervision and no orphans: a supervised local farm brings back a node, the world and the name
server that die (SIGKILL), with backoff and a limit; the children of ``farm run`` die with it
however it ends, SIGKILL included; ``farm ns`` on a busy port says so in one line."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from control_pc.farm.client import SensorFarm
from control_pc.launcher import LocalFarm, RestartPolicy, ServiceEvent, free_port, interrupts_deferred
from tests.helpers import PYTHON, REPO, write_sensor_config
from tests.helpers import wait_until as _wait


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead: it only waits for its parent to read its exit status
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_an_interrupt_inside_a_spawn_waits_until_the_child_is_on_the_books():
    done = []
    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # Python's Ctrl-C
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupts_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # the handler would have run here
                done.append("registered")
        assert done == ["registered"]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        with interrupts_deferred():  # nothing pending: nothing raised
            done.append("again")
        assert done == ["registered", "again"]
    finally:
        signal.signal(signal.SIGINT, before)


def test_restart_policy_backs_off_and_checks_its_numbers():
    p = RestartPolicy(max_restarts=5, backoff_first_s=0.5, backoff_max_s=3.0)
    assert [p.delay_s(n) for n in range(1, 6)] == [0.0, 0.5, 1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match="backoff_first_s"):
        RestartPolicy(backoff_first_s=2.0, backoff_max_s=1.0)
    with pytest.raises(ValueError, match="max_restarts"):
        RestartPolicy(max_restarts=-1)
    event = ServiceEvent("node 'ring'", 10, -9, died_at_s=112.0, attempt=1, restarted_at_s=112.01,
                         up_at_s=113.5)
    assert event.describe(t0_s=100.0) == ("node 'ring' died at t=12.0 s (killed by signal 9),"
                                          " restarted after 1.5 s (restart 1)")
    spent = ServiceEvent("world", 11, 1, died_at_s=105.0)
    assert "restarts were spent" in spent.describe(100.0) and "exit code 1" in spent.describe(100.0)


@pytest.mark.slow
def test_supervised_farm_brings_back_a_killed_node_and_name_server_then_gives_up(tmp_path, recording):
    ns_port, port = free_port(), free_port()
    cfg = write_sensor_config(tmp_path / "ring.yaml", "ring", recording, port, ns_port)
    policy = RestartPolicy(max_restarts=2, backoff_first_s=0.2, backoff_max_s=0.2)
    with LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs", supervise=policy) as local, \
            SensorFarm("127.0.0.1", ns_port, stale_after_s=0.1, discovery_period_s=0.2) as farm:
        local.start_name_server()
        local.start_node(str(cfg), port=port, finger="ring")
        assert farm.wait_for(["ring"], timeout_s=30)
        ping = subprocess.run([PYTHON, "-m", "control_pc.cli", "ping", "--config", str(cfg)], cwd=REPO,
                              capture_output=True, text=True, timeout=60)
        assert ping.returncode == 0 and ping.stdout.strip().endswith(": ring"), ping.stdout + ping.stderr
        first = local.nodes["ring"].pid
        os.kill(first, signal.SIGKILL)
        assert _wait(lambda: local.events and local.events[-1].up_at_s is not None, 30)
        assert local.nodes["ring"].pid != first and local.events[-1].attempt == 1
        assert farm.wait_for(["ring"], timeout_s=30)  # fresh readings again, the same URI
        old_ns = local.ns.pid
        os.kill(old_ns, signal.SIGKILL)
        assert _wait(lambda: len(local.events) == 2 and local.events[-1].up_at_s is not None, 30)
        assert local.events[-1].service == "name server" and local.ns.pid != old_ns
        # the node re-registers in the new name server and a fresh client finds it
        with SensorFarm("127.0.0.1", ns_port, stale_after_s=0.1, discovery_period_s=0.2) as again:
            assert again.wait_for(["ring"], timeout_s=30)
        # two more deaths: the second restart, then the limit
        os.kill(local.nodes["ring"].pid, signal.SIGKILL)
        assert _wait(lambda: local.restarts()["node 'ring'"] == 2 and local.events[-1].up_at_s, 30)
        os.kill(local.nodes["ring"].pid, signal.SIGKILL)
        assert _wait(lambda: local.failed == ["node 'ring'"], 10)
        time.sleep(0.3)
        assert local.nodes["ring"].poll() is not None  # it stays down
    log = (tmp_path / "logs").glob("*.log")
    assert any("sensor 'ring'" in p.read_text(errors="replace") for p in log)


@pytest.mark.slow
def test_a_standby_node_takes_over_from_a_killed_one_and_a_new_standby_loads(tmp_path, recording):
    ns_port, port = free_port(), free_port()
    cfg = write_sensor_config(tmp_path / "ring.yaml", "ring", recording, port, ns_port)
    policy = RestartPolicy(standby_nodes=True)
    with LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs", supervise=policy) as local, \
            SensorFarm("127.0.0.1", ns_port, stale_after_s=0.1, discovery_period_s=0.2) as farm:
        local.start_name_server()
        local.start_node(str(cfg), port=port, finger="ring")
        assert farm.wait_for(["ring"], timeout_s=30)
        local.start_standbys()
        standby = local._services["node:ring"].standby  # noqa: SLF001 - what the test is about
        assert standby is not None and standby.poll() is None
        assert local.wait_standbys(timeout_s=60) == 1  # it says so once loaded, not before
        assert "on standby" in (tmp_path / "logs" / "sensor-ring.log").read_text()
        os.kill(local.nodes["ring"].pid, signal.SIGKILL)
        assert _wait(lambda: local.events and local.events[-1].up_at_s is not None, 30)
        assert local.nodes["ring"].pid == standby.pid == local.events[-1].new_pid
        assert farm.wait_for(["ring"], timeout_s=30)
        # serving, every thread of it (those it started while loading too) is back at nice 0
        assert _thread_nices(standby.pid) == {0}
        assert _wait(lambda: local._services["node:ring"].standby is not None, 5)  # noqa: SLF001
        replacement = local._services["node:ring"].standby  # noqa: SLF001
        assert replacement.pid != standby.pid and os.getpriority(os.PRIO_PROCESS, replacement.pid) >= 10
    assert standby.poll() is not None and replacement.poll() is not None  # both gone with the farm


def _thread_nices(pid: int) -> set:
    tasks = Path(f"/proc/{pid}/task").iterdir()
    return {int((t / "stat").read_text().split(")")[-1].split()[16]) for t in tasks}


@pytest.mark.slow
def test_waiting_for_standbys_ends_when_one_dies_before_it_is_ready(tmp_path, recording):
    ns_port, port = free_port(), free_port()
    cfg = write_sensor_config(tmp_path / "ring.yaml", "ring", recording, port, ns_port)
    policy = RestartPolicy(standby_nodes=True)
    with LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs", supervise=policy) as local:
        local.start_name_server()
        local.start_node(str(cfg), port=port, finger="ring")
        local.start_standbys()
        local._services["node:ring"].standby.kill()  # noqa: SLF001 - dies while it loads
        t0 = time.monotonic()
        assert local.wait_standbys(timeout_s=60) == 0
        assert time.monotonic() - t0 < 30  # told by the pipe's end, not by the timeout


@pytest.mark.slow
def test_an_unsupervised_farm_leaves_a_dead_node_dead(tmp_path, recording):
    ns_port, port = free_port(), free_port()
    cfg = write_sensor_config(tmp_path / "ring.yaml", "ring", recording, port, ns_port)
    with LocalFarm(ns_port=ns_port, log_dir=tmp_path / "logs") as local:
        local.start_name_server()
        local.start_node(str(cfg), port=port, finger="ring")
        local.kill_node("ring")
        time.sleep(0.5)
        assert local.nodes["ring"].poll() is not None and local.events == []


def _children_of(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except (FileNotFoundError, ProcessLookupError):
            continue
        if int(stat.split(")")[-1].split()[1]) == pid:
            out.append(int(entry.name))
    return out


def _farm_run(tmp_path: Path) -> subprocess.Popen:
    return subprocess.Popen([PYTHON, "-m", "control_pc.cli", "run", "exp1", "--trials", "1", "--masses",
                             "100", "--inputs", "step", "--no-baselines", "--out", str(tmp_path / "out")],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


@pytest.mark.slow
@pytest.mark.parametrize("when", ["starting", "running"])
def test_sigkill_of_farm_run_leaves_no_child(tmp_path, when):
    """SIGKILL of ``farm run`` (no handler, no finally runs): the kernel's parent-death signal ends
    every child, during the start-up and once the trials run."""
    run = _farm_run(tmp_path)
    try:
        want = 7 if when == "running" else 2  # name server, world, five nodes
        assert _wait(lambda: len(_children_of(run.pid)) >= want, 120, 0.05), _children_of(run.pid)
        if when == "running":
            # the trials have started once the tick log grows
            ticks = lambda: list((tmp_path / "out").glob("exp1/*/ticks.csv"))  # noqa: E731
            assert _wait(lambda: ticks() and ticks()[0].stat().st_size > 20_000, 240, 0.2)
        children = _children_of(run.pid)
        run.send_signal(signal.SIGKILL)
        run.wait(10)
        assert _wait(lambda: not any(_alive(c) for c in children), 15), [c for c in children if _alive(c)]
    finally:
        if run.poll() is None:
            run.kill()


@pytest.mark.slow
def test_sigint_during_start_up_stops_every_child_and_says_so(tmp_path):
    run = subprocess.Popen([PYTHON, "-m", "control_pc.cli", "run", "exp1", "--trials", "1", "--masses", "100",
                            "--inputs", "step", "--no-baselines", "--out", str(tmp_path / "out")],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert _wait(lambda: len(_children_of(run.pid)) >= 3, 120, 0.05)
        children = _children_of(run.pid)
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=180)  # a loaded machine is slow to stop seven processes
        assert run.returncode == 130
        assert "Traceback" not in out, out[-3000:]
        assert not any(_alive(c) for c in children)
    finally:
        if run.poll() is None:
            run.kill()


def test_farm_ns_on_a_busy_port_says_so_in_one_line():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = subprocess.run([PYTHON, "-m", "control_pc.cli", "ns", "--port", str(port)], cwd=REPO,
                             capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    text = (out.stdout + out.stderr).strip()
    assert "Traceback" not in text and len(text.splitlines()) == 1, text
    assert f"127.0.0.1:{port}" in text and "in use" in text


def test_compose_services_restart_and_ping_their_own_address_as_health_check():
    """Every long-running service restarts and its health check is `farm ping` of its own URI (the
    address and port its command listens on); the one-shot controller does not restart."""
    from control_pc.cli import build_parser
    from tests.test_deployment import COMPOSE, RIG, load

    base, rig = load(COMPOSE)["services"], load(RIG)["services"]
    for name, svc in base.items():
        if name == "controller":
            assert svc["restart"] == "no"
            continue
        assert svc["restart"] == "unless-stopped", name
        test = svc["healthcheck"]["test"]
        assert test[:3] == ["CMD", "farm", "ping"], name
        args = build_parser().parse_args(test[2:])
        cmd = svc["command"]
        host = cmd[cmd.index("--host") + 1]
        port = cmd[cmd.index("--port") + 1]
        assert args.uri.endswith(f"@{host}:{port}"), (name, args.uri)
        if name.startswith("sensor-"):
            finger = name.split("-", 1)[1]
            assert args.uri.startswith(f"PYRO:microtac.sensor.{finger}@")
            rig_uri = rig[name]["healthcheck"]["test"][-1]
            rig_cfg = REPO / "configs" / "sensors" / "rig" / f"{finger}.yaml"
            node = yaml.safe_load(rig_cfg.read_text())["node"]
            assert rig_uri == f"PYRO:microtac.sensor.{finger}@{node['host']}:{node['port']}"


def test_farm_ping_of_nothing_fails_in_one_line():
    uri = f"PYRO:microtac.world@127.0.0.1:{free_port()}"
    out = subprocess.run([PYTHON, "-m", "control_pc.cli", "ping", uri, "--timeout", "1"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1
    assert "did not answer" in out.stderr


def test_systemd_unit_runs_a_rig_node_per_finger_and_restarts_it():
    import configparser

    from control_pc.cli import build_parser

    unit = configparser.ConfigParser(interpolation=None, strict=False)
    unit.read(REPO / "deploy" / "systemd" / "microtac-node@.service")
    service = unit["Service"]
    assert service["Restart"] == "on-failure" and float(service["RestartSec"]) <= 1.0
    exec_start = service["ExecStart"].split()
    assert exec_start[0].endswith("/farm")
    for finger in ("thumb", "index", "middle", "ring", "little"):
        argv = [a.replace("%i", finger) for a in exec_start[1:]]
        args = build_parser().parse_args(argv)
        assert args.func.__name__ == "cmd_sensor"
        assert (REPO / args.config).is_file(), args.config
    assert "farm ping --quiet --config configs/sensors/rig/%i.yaml" in service["ExecStartPost"]


@pytest.mark.slow
def test_the_world_dying_for_good_ends_the_run_in_one_line_with_the_finished_trials(tmp_path):
    """The world service SIGKILLed in the second trial with no restarts left (``--max-restarts
    0``): ``farm run`` ends with one line naming it, writes the summary of the first trial, exits
    4, prints no traceback and leaves no child."""
    run = subprocess.Popen([PYTHON, "-m", "control_pc.cli", "run", "exp1", "--trials", "2", "--masses", "100",
                            "--inputs", "step", "--no-baselines", "--max-restarts", "0",
                            "--out", str(tmp_path / "out")],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        trials = lambda: list((tmp_path / "out").glob("exp1/*/trials.jsonl"))  # noqa: E731
        assert _wait(lambda: trials() and trials()[0].read_text().count("\n") >= 1, 600, 0.2)
        time.sleep(2.0)  # into the second trial
        children = _children_of(run.pid)
        world = [c for c in children if " world " in Path(f"/proc/{c}/cmdline").read_bytes()
                 .replace(b"\0", b" ").decode()]
        assert len(world) == 1
        os.kill(world[0], signal.SIGKILL)
        out, _ = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 4, out[-3000:]
    assert "Traceback" not in out
    last = [line for line in out.splitlines() if line.strip()][-1]
    assert last.startswith("the run ended after 1 of 2 trials: trial") and "world died" in last, last
    assert last.endswith("(exit status 4)"), last
    folder = next((tmp_path / "out").glob("exp1/*/"))
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["trials"] == 1 and summary["ended"] and summary["passed"] is False
    assert any(s.startswith("world died") for s in summary["services"])
    assert not any(_alive(c) for c in children)


def test_a_standby_loads_at_nice_10_only_where_it_can_take_the_normal_priority_back(monkeypatch):
    import resource

    from control_pc.launcher import standby_nice

    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    monkeypatch.setattr(os, "getpriority", lambda which, who: 0)
    monkeypatch.setattr(resource, "getrlimit", lambda what: (0, 0))  # the usual user: may not lower
    assert standby_nice() == 0
    monkeypatch.setattr(resource, "getrlimit", lambda what: (20, 20))  # may go back to nice 0
    assert standby_nice() == 10
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    monkeypatch.setattr(resource, "getrlimit", lambda what: (0, 0))
    assert standby_nice() == 10
