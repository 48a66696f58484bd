"""``farm world``: the simulated world as a real-time Pyro5 service.

Example::

    farm ns &
    farm world --config my_world.yaml --port 9110           # overrides of the built-in parameters
    farm sensor --config configs/sensors/live/index.yaml     # a fingertip rendering the world
"""

from __future__ import annotations

import logging
import signal

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    w = subparsers.add_parser("world", help="run the simulated world (cup, rice, hand, arm, leader)"
                                            " as a real-time service")
    w.add_argument("--config", default=None, help="YAML overrides of the built-in world parameters")
    w.add_argument("--host", default="127.0.0.1", help="address the world's daemon listens on")
    w.add_argument("--port", type=int, default=9110, help="the world's daemon port")
    w.add_argument("--ns-host", default="127.0.0.1", help="name server to register in")
    w.add_argument("--ns-port", type=int, default=9090, help="name server port")
    w.add_argument("--seed", type=int, default=None, help="the world's seed (None: the config's)")
    w.add_argument("--object", choices=["cup", "bar"], default=None, help="what the hand will hold")
    w.add_argument("--period-ms", type=float, default=2.0, help="how often the world advances")
    w.add_argument("--tls", metavar="DIR", default=None,
                   help="mutual TLS with world.crt from `farm certs DIR --world-host HOST`")
    w.add_argument("--speed", type=float, default=1.0,
                   help="simulated seconds per wall-clock second (1: real time; 0.5 on a machine too"
                        " small for five cameras in real time, with the cameras and the loop slowed"
                        " to match: `farm run --speed`)")
    w.set_defaults(func=run_world)


def run_world(args) -> int:
    import Pyro5

    from microtac_farm.sim.world.params import load_world_params
    from microtac_farm.sim.world.service import WorldServer

    overrides = {}
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.object is not None:
        overrides["obj"] = args.object
    from microtac_farm import resources

    params = load_world_params(resources.user_path(args.config) if args.config else None, overrides)
    if not 0 < args.speed <= 1:
        raise SystemExit(f"farm world: --speed {args.speed} must be in (0, 1]")
    Pyro5.config.POLLTIMEOUT = 0.2
    server = WorldServer(params, args.host, args.port, args.ns_host, args.ns_port, args.period_ms / 1000.0,
                         speed=args.speed, tls_dir=args.tls)

    def _on_signal(signum, _frame):
        log.info("signal %d: stopping the world", signum)
        server.stop()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    server.serve()
    return 0
