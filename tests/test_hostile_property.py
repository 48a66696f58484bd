"""Random arguments at every exposed method of a real node and of the real world service, as the
controller (so the argument checks, not the access checks, answer) and as a stranger: every call
returns or raises a named error of ours or a Python argument error, never hangs or breaks the
connection, and afterwards the node still delivers at its rate and the world's clock still runs."""

from __future__ import annotations

import math
import time

import Pyro5.api
import Pyro5.errors
import pytest

pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from microtac_farm.common.errors import FarmError  # noqa: E402
from microtac_farm.node.daemon import SensorService  # noqa: E402
from microtac_farm.node.security import controller_proxy  # noqa: E402
from microtac_farm.sim.world.service import WorldService  # noqa: E402
from tests.test_security import REPLAY_HZ, _node_rate_hz, guarded  # noqa: E402, F401

SCALARS = st.one_of(st.none(), st.booleans(), st.integers(min_value=-(2 ** 70), max_value=2 ** 70),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=30),
                    st.binary(max_size=30), st.sampled_from(["raw", "processed", "reference", "pregrasp",
                                                             "grasp", "cup", "bar", "index"]),
                    st.floats(min_value=-0.5, max_value=0.5))
ARGS = st.lists(st.one_of(SCALARS, st.lists(SCALARS, max_size=7), st.dictionaries(st.text(max_size=5),
                                                                                    SCALARS, max_size=3)),
                max_size=3)


def _exposed(cls) -> list[str]:
    return sorted(n for n in dir(cls) if not n.startswith("_") and callable(getattr(cls, n))
                  and getattr(getattr(cls, n), "_pyroExposed", False))


NODE_METHODS = _exposed(SensorService)
WORLD_METHODS = _exposed(WorldService)
# ours; Python's own "takes 2 positional arguments but 4 were given"; the builtin ValueError and
# RuntimeError a node's stage calls (capture, process, predict, ...) raise for clients of any kind
NAMED = (FarmError, TypeError, ValueError, RuntimeError)


def _fire(proxy, method: str, args: list) -> None:
    t0 = time.monotonic()
    try:
        getattr(proxy, method)(*args)
    except NAMED as exc:
        assert str(exc), (method, args)
    except Pyro5.errors.PyroError as exc:  # a broken connection, a timeout or an unnamed error
        pytest.fail(f"{method}{tuple(args)!r:.200}: {type(exc).__name__}: {exc}")
    # the longest any call may hold its caller: a long-poll of 5 s
    assert time.monotonic() - t0 < 5.0 + 1.0, (method, args)


@pytest.mark.slow
def test_every_exposed_method_refuses_random_arguments_by_name(guarded):  # noqa: F811
    local, node_uri, world_uri = guarded
    assert {"read_next", "capture_reference", "set_phase", "image"} <= set(NODE_METHODS)
    assert {"command_hand", "advance", "reset_world", "contact_state"} <= set(WORLD_METHODS)
    proxies = {"node": controller_proxy(node_uri, local.control_token, timeout_s=7.0),
               "world": controller_proxy(world_uri, local.control_token, timeout_s=7.0),
               "stranger-node": Pyro5.api.Proxy(node_uri), "stranger-world": Pyro5.api.Proxy(world_uri)}
    for p in proxies.values():
        p._pyroTimeout, p._pyroSerializer = 7.0, "msgpack"

    @settings(max_examples=300, deadline=None, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(target=st.sampled_from(sorted(proxies)), data=st.data(), args=ARGS)
    def fire(target, data, args):
        methods = WORLD_METHODS if target.endswith("world") else NODE_METHODS
        _fire(proxies[target], data.draw(st.sampled_from(methods)), args)

    try:
        fire()
        world = proxies["world"]
        world.reset_world(0, "cup")
        t0 = world.time_s()
        time.sleep(0.3)
        assert world.time_s() > t0 and math.isfinite(world.time_s())  # the world's clock still runs
        assert world.hand_state()["command_ticks"] >= 0
    finally:
        for p in proxies.values():
            p._pyroRelease()
    assert _node_rate_hz(local) > 0.8 * REPLAY_HZ
