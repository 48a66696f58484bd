"""Who may change a node's and the world's state, what they refuse, and the limits they keep: real
name server, node and world processes on 127.0.0.1 (``docs/security.md``)."""

from __future__ import annotations

import math
import socket
import time

import Pyro5.api
import Pyro5.errors
import pytest

from control_pc.farm.client import SensorFarm
from control_pc.launcher import LocalFarm, free_port
from microtac_farm.common.errors import AccessDeniedError, BadArgumentError
from microtac_farm.node.daemon import SENSOR_KIND, finger_tag, name_server_proxy
from microtac_farm.node.security import HANDSHAKE_TIMEOUT_S, MAX_MESSAGE_BYTES, controller_proxy
from microtac_farm.sim.world.service import find_world
from tests.helpers import write_sensor_config

REPLAY_HZ = 60.0


@pytest.fixture(scope="module")
def guarded(tmp_path_factory, recording):
    """A name server, the index node replaying a recording and the world, with this run's token."""
    tmp = tmp_path_factory.mktemp("guarded")
    ns_port, node_port, world_port = free_port(), free_port(), free_port()
    local = LocalFarm(ns_port=ns_port, log_dir=tmp / "logs")
    try:
        local.start_name_server()
        local.start_world(world_port)
        cfg = write_sensor_config(tmp / "index.yaml", "index", recording, node_port, ns_port)
        local.start_node(str(cfg), port=node_port, finger="index")
        node_uri = f"PYRO:microtac.sensor.index@127.0.0.1:{node_port}"
        world_uri = find_world("127.0.0.1", ns_port)
        yield local, node_uri, world_uri
    finally:
        local.close()


def _stranger(uri: str) -> Pyro5.api.Proxy:
    proxy = Pyro5.api.Proxy(uri)
    proxy._pyroTimeout = 6.0
    proxy._pyroSerializer = "msgpack"
    return proxy


def _node_rate_hz(local: LocalFarm, seconds: float = 1.5) -> float:
    with SensorFarm("127.0.0.1", local.ns_port, stale_after_s=0.2) as farm:
        assert farm.wait_for(["index"], timeout_s=10)
        first = farm.latest("index", max_age_s=1.0).frame_index
        t0 = time.monotonic()
        time.sleep(seconds)
        return (farm.latest("index", max_age_s=1.0).frame_index - first) / (time.monotonic() - t0)


@pytest.mark.slow
def test_a_stranger_reads_but_cannot_take_a_reference_or_set_the_phase(guarded):
    local, node_uri, _ = guarded
    with _stranger(node_uri) as node:
        assert node.read_next(-1, 5.0)["finger"] == "index"  # listening comes before the first reading
        with pytest.raises(AccessDeniedError, match="capture_reference is the controller's alone"):
            node.capture_reference()
        with pytest.raises(AccessDeniedError, match="set_phase"):
            node.set_phase("pregrasp")
    with controller_proxy(node_uri, "not-the-token") as wrong, \
            pytest.raises(Pyro5.errors.CommunicationError, match="control token refused"):
        wrong.ping()


@pytest.mark.slow
def test_the_controller_takes_one_reference_per_pregrasp(guarded):
    local, node_uri, _ = guarded
    with controller_proxy(node_uri, local.control_token, timeout_s=3.0) as node:
        assert node.set_phase("pregrasp") == "pregrasp"
        assert node.capture_reference()["shape"] == [135, 240]
        assert node.phase() == "grasp"  # taking it ends the phase
        with pytest.raises(AccessDeniedError, match="refused in the 'grasp' phase"):
            node.capture_reference()
        with pytest.raises(BadArgumentError, match="set_phase: phase must be one of pregrasp, grasp"):
            node.set_phase("squeeze")
        node.set_phase("pregrasp")
        node.capture_reference()


@pytest.mark.slow
def test_the_world_moves_only_for_the_controller_and_refuses_bad_numbers(guarded):
    local, _, world_uri = guarded
    with _stranger(world_uri) as world:
        assert world.hand_state()["active"] in (True, False)  # reading is open
        for call, args in (("command_hand", (7000,)), ("advance", (0.01,)), ("reset_world", (1,)),
                           ("add_rice", (0.1,)), ("command_arm_velocity", ([0.0] * 6,)),
                           ("stop_arm", ()), ("start_leader", ()), ("activate_hand", (True,))):
            with pytest.raises(AccessDeniedError, match=f"{call} is the controller's alone"):
                getattr(world, call)(*args)
    with controller_proxy(world_uri, local.control_token, timeout_s=3.0) as world:
        t0 = world.time_s()
        with pytest.raises(BadArgumentError, match=r"command_hand: position_ticks .* got nan"):
            world.command_hand(math.nan)
        with pytest.raises(BadArgumentError, match=r"command_arm_velocity: velocity\[5\] .* got inf"):
            world.command_arm_velocity([0, 0, 0, 0, 0, math.inf])
        with pytest.raises(BadArgumentError, match=r"advance: dt_s must be a finite number in \[0, 0.1\]"):
            world.advance(15)
        with pytest.raises(BadArgumentError, match="advance: dt_s"):
            world.advance(-1)
        with pytest.raises(BadArgumentError, match="add_rice: mass_kg"):
            world.add_rice(1e6)
        with pytest.raises(BadArgumentError, match="reset_world: obj must be one of cup, bar"):
            world.reset_world(3, "anvil")
        assert world.command_hand(7000) == 7000
        world.command_hand(0)
        time.sleep(0.3)
        assert world.time_s() > t0 + 0.1  # the world's clock still runs


@pytest.mark.slow
def test_hostile_node_calls_are_refused_by_name_and_the_node_keeps_its_rate(guarded):
    local, node_uri, _ = guarded
    with _stranger(node_uri) as node:
        t0 = time.monotonic()
        with pytest.raises(BadArgumentError, match=r"read_next: timeout_s .* got nan"):
            node.read_next(10 ** 9, math.nan)
        with pytest.raises(BadArgumentError, match="read_next: after_index must be an integer"):
            node.read_next("7")
        with pytest.raises(BadArgumentError, match="image: stage must be one of raw, processed, reference"):
            node.image("thermal")
        assert time.monotonic() - t0 < 1.0
        # a 1 MB argument: refused, the reply short and with no traceback or directories
        with pytest.raises(BadArgumentError, match="image: stage") as refused:
            node.image("x" * 1_000_000)
        assert len(str(refused.value)) < 400 and "/" not in str(refused.value)
        assert not getattr(refused.value, "_pyroTraceback", None)
        # over the message-size limit: the node drops the connection before reading it
        with pytest.raises(Pyro5.errors.CommunicationError):
            node.image("x" * (MAX_MESSAGE_BYTES + 1))
    assert _node_rate_hz(local) > 0.8 * REPLAY_HZ


@pytest.mark.slow
def test_a_hundred_idle_sockets_do_not_lock_a_client_out(guarded):
    local, node_uri, _ = guarded
    targets = [("127.0.0.1", local.ns_port), ("127.0.0.1", int(node_uri.rsplit(":", 1)[1]))]
    idle: list[socket.socket] = []
    try:
        for address in targets:
            for _ in range(100):
                idle.append(socket.create_connection(address, timeout=2.0))
        t0 = time.monotonic()
        with name_server_proxy("127.0.0.1", local.ns_port, timeout_s=HANDSHAKE_TIMEOUT_S + 5) as ns:
            assert ns.lookup("microtac.sensor.index")
        with _stranger(node_uri) as node:
            node._pyroTimeout = HANDSHAKE_TIMEOUT_S + 5
            assert node.ping() == "index"
        assert time.monotonic() - t0 < 2 * HANDSHAKE_TIMEOUT_S + 3
    finally:
        for s in idle:
            s.close()
    assert _node_rate_hz(local) > 0.8 * REPLAY_HZ


@pytest.mark.slow
def test_a_client_that_has_shaken_hands_may_pause_longer_than_the_handshake_timeout(guarded):
    _local, node_uri, _ = guarded
    with _stranger(node_uri) as node:
        assert node.ping() == "index"
        time.sleep(HANDSHAKE_TIMEOUT_S + 1.0)
        assert node.ping() == "index"  # the same connection


@pytest.mark.slow
def test_the_farm_keeps_a_finger_pinned_against_a_strangers_registration(guarded):
    local, node_uri, _ = guarded
    fake = f"PYRO:microtac.sensor.index@127.0.0.1:{free_port()}"
    with SensorFarm("127.0.0.1", local.ns_port, stale_after_s=0.2, discovery_period_s=0.1) as farm:
        assert farm.wait_for(["index"], timeout_s=10)
        assert farm.pinned_uris["index"] == node_uri
        with name_server_proxy("127.0.0.1", local.ns_port) as ns:
            deadline = time.monotonic() + 1.5
            while time.monotonic() < deadline:  # faster than the node's registrar
                ns.register("microtac.sensor.index", fake, metadata={SENSOR_KIND, finger_tag("index")})
                time.sleep(0.1)
        assert fake in farm.refused_uris["index"] and "refusing to follow" in farm.refused_uris["index"]
        assert farm._pollers["index"].uri == node_uri
        assert not farm.cache.status("index").stale  # still reading the real node


def test_the_rig_pins_each_node_from_its_sensor_config():
    from control_pc.farm.client import uris_from_configs
    from tests.helpers import REPO

    uris = uris_from_configs(str(REPO / "configs" / "sensors" / "rig"))
    assert uris["index"] == "PYRO:microtac.sensor.index@10.0.0.12:9102"
    assert len(set(uris.values())) == 5


@pytest.mark.slow
def test_a_uri_pinned_from_config_wins_over_the_name_server(guarded):
    local, node_uri, _ = guarded
    elsewhere = f"PYRO:microtac.sensor.index@127.0.0.1:{free_port()}"
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:  # the node's registrar has its entry back
        with name_server_proxy("127.0.0.1", local.ns_port) as ns:
            if str(ns.lookup("microtac.sensor.index")) == node_uri:
                break
        time.sleep(0.2)
    with SensorFarm("127.0.0.1", local.ns_port, discovery_period_s=0.1,
                    pinned_uris={"index": elsewhere}) as farm:
        assert node_uri in farm.refused_uris["index"]  # the real node, but not where the config says
        assert farm._pollers["index"].uri == elsewhere
        assert farm.cache.status("index").stale

