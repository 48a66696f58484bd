"""The distributed mock rig on loopback: a real name server, the world as a real-time Pyro5
service, five sensor nodes rendering the world's contacts live with the twin, the farm client,
and the mock hand commanding the world over Pyro5."""

from __future__ import annotations

import time

import pytest

from control_pc.farm.client import SensorFarm
from control_pc.hardware.mock import MockArm, MockHand
from control_pc.launcher import LocalFarm, free_port
from microtac_farm import FINGERS
from microtac_farm.node.daemon import SENSOR_KIND  # noqa: F401  (the metadata the farm looks for)
from microtac_farm.node.security import controller_proxy
from microtac_farm.sim.world.service import find_world
from tests.helpers import REPO

pytestmark = pytest.mark.slow  # the world service and live nodes run as processes


@pytest.fixture(scope="module")
def live_rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    ns_port, world_port = free_port(), free_port()
    local = LocalFarm(ns_port=ns_port, log_dir=tmp / "logs")
    local.start_name_server()
    local.start_world(world_port)
    ports = {}
    for finger in FINGERS:
        ports[finger] = free_port()
        local.start_node(str(REPO / "configs" / "sensors" / "live" / f"{finger}.yaml"), port=ports[finger],
                         finger=finger, wait=False,
                         overrides={"source.world.ns_port": ns_port})
    farm = SensorFarm("127.0.0.1", ns_port, stale_after_s=0.2, discovery_period_s=0.2).start()
    try:
        assert farm.wait_for(FINGERS, timeout_s=60), [s.reason for s in farm.status()]
        yield local, farm, ns_port, ports
    finally:
        farm.close()
        local.close()


def _capture_references(ports, token):
    for finger, port in ports.items():
        with controller_proxy(f"PYRO:microtac.sensor.{finger}@127.0.0.1:{port}", token) as p:
            p.set_phase("pregrasp")
            p.capture_reference()


def test_hand_closing_on_the_world_shows_in_the_live_fingertips(live_rig):
    local, farm, ns_port, ports = live_rig
    world = controller_proxy(find_world("127.0.0.1", ns_port), local.control_token)
    hand, arm = MockHand(world), MockArm(world)
    assert hand.limits_ticks == (0, 19000)
    _capture_references(ports, local.control_token)  # the hand is open: every fingertip is out of contact
    time.sleep(0.5)
    before = {f: farm.latest(f, 0.5).ssim for f in FINGERS}
    assert all(v > 0.999 for v in before.values()), before
    hand.activate()
    hand.set_position(7300)
    deadline = time.monotonic() + 10
    while hand.position_ticks() < 7250 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.8)
    truth = world.truth()
    after = {f: farm.latest(f, 0.5).ssim for f in FINGERS}
    assert truth["fz_sum_n"] > 1.0
    assert after["thumb"] < 0.99, after  # the thumb presses hardest (it faces four fingers)
    assert hand.current_ma() > 100
    assert arm.tcp_pose().shape == (6,) and arm.fault() == ""
    hand.set_position(-50)  # clamped to the open limit
    assert world.hand_state()["command_ticks"] == 0
    world._pyroRelease()


def test_the_world_service_advances_speed_simulated_seconds_a_wall_clock_second():
    import time

    from microtac_farm.sim.world.service import RealTimeRunner

    class Counting:
        advanced = 0.0

        def advance(self, dt_s):
            self.advanced += dt_s

    api = Counting()
    runner = RealTimeRunner(api, period_s=0.002, speed=0.5)
    t0 = time.monotonic()
    runner.start()
    time.sleep(0.3)
    runner.stop()
    runner.join(1.0)
    wall = time.monotonic() - t0
    # never more than half the wall clock; a loaded machine may catch up less (50 ms at most a call)
    assert 0.1 * wall < api.advanced <= 0.5 * wall + 1e-9
