"""The ``farm`` command.

Examples::

    farm ns --host 127.0.0.1 --port 9090                       # a name server
    farm sensor --config configs/sensors/index.yaml            # one sensor node
    farm sensor --config configs/sensors/index.yaml --set source.rate_hz=30
    farm status --ns 127.0.0.1:9090                            # what a running farm is doing
    farm demo --duration 20                                    # the embedded default, all local
    farm ping PYRO:microtac.sensor.index@10.0.0.12:9102        # health check: 0 if it answers
    farm hand /dev/ttyUSB0                                     # what the SoftHand reports
    farm paths                                                 # where configs and weights are found
    farm rig-check --ns 10.0.0.1:9090 --hand softhand:/dev/ttyUSB0 --arm ur5:10.0.0.2 --move
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import Optional

import yaml

from microtac_farm.common.errors import FarmError

LOG_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT")
    return host, int(port)


def _set_pair(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE (e.g. source.rate_hz=30)")
    try:
        return key, yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise argparse.ArgumentTypeError(f"value of {key}: {exc}") from exc


def _nested(pairs: list[tuple[str, object]]) -> dict:
    out: dict = {}
    for key, value in pairs:
        holder = out
        parts = key.split(".")
        for part in parts[:-1]:
            holder = holder.setdefault(part, {})
        holder[parts[-1]] = value
    return out


def cmd_ns(args) -> int:
    from microtac_farm.node import security

    security.harden()
    if args.tls:
        security.enable_tls(args.tls, "ns")
    security.serve_name_server(args.host, args.port, broadcast=args.broadcast)
    return 0


def sensor_config(args):
    """``farm sensor``'s config: the file, then ``--set`` and the address options over it; the paths
    given here resolve against the working folder, else the data root (``microtac_farm.resources``).
    A ``--set`` key that names no config key is refused, with the closest one."""
    from microtac_farm import resources
    from microtac_farm.node.config import PATH_KEYS, SensorConfig, check_override_key, load_sensor_config

    for key, value in args.set or []:
        try:
            check_override_key(SensorConfig, key)
        except FarmError as exc:
            raise FarmError(f"--set {key}={value}: {exc}") from exc
    overrides = _nested(args.set or [])
    for keys in PATH_KEYS:  # paths given here: the working folder's, else the data root's
        holder = overrides
        for key in keys[:-1]:
            holder = holder.get(key) if isinstance(holder, dict) else None
        if isinstance(holder, dict) and isinstance(holder.get(keys[-1]), str):
            holder[keys[-1]] = str(resources.user_path(holder[keys[-1]]))
    node = overrides.setdefault("node", {})
    if args.host:
        node["host"] = args.host
    if args.port:
        node["port"] = args.port
    if args.tls:
        node["tls_dir"] = os.path.abspath(args.tls)  # the working folder's, not the config's
    if args.ns_host or args.ns_port:
        ns = node.setdefault("name_server", {})
        if args.ns_host:
            ns["host"] = args.ns_host
        if args.ns_port:
            ns["port"] = args.ns_port
    return load_sensor_config(resources.user_path(args.config), overrides)


def cmd_sensor(args) -> int:
    import Pyro5

    from microtac_farm.node.daemon import run_node

    config = sensor_config(args)
    Pyro5.config.POLLTIMEOUT = 0.2  # the request loop notices a stop request within 0.2 s
    log = logging.getLogger("farm.sensor")
    if config.description:
        log.info("sensor '%s': %s", config.finger, config.description)
    if config.model is None:
        log.info("sensor '%s' runs no model: its readings carry SSIM only, no forces", config.finger)
    return run_node(config, standby=args.standby, ready_fd=args.ready_fd)


def cmd_ping(args) -> int:
    """A health check (docker, systemd): exit 0 if the Pyro5 object at ``uri`` answers ``ping()``
    within the timeout, else one line on stderr and exit 1."""
    import Pyro5.api
    import Pyro5.errors

    if args.timeout <= 0 or args.timeout > 60:
        raise FarmError(f"--timeout must be in (0, 60] s, got {args.timeout}")
    if (args.uri is None) == (args.config is None):
        raise FarmError("farm ping: give a URI or --config (a sensor config: the node it describes)")
    from microtac_farm.node.security import enable_tls

    if args.tls:  # the rig's nodes and name server refuse a client without the farm's certificate
        enable_tls(args.tls, args.tls_as)
    if args.config is not None:
        from microtac_farm.node.config import load_sensor_config

        cfg = load_sensor_config(args.config)
        node = cfg.node
        if node.tls_dir and not args.tls:  # the node's own certificate, as its config says
            enable_tls(node.tls_dir, cfg.finger)
        args.uri = f"PYRO:{cfg.object_id}@{node.nat_host or node.host}:{node.nat_port or node.port}"
    try:
        with Pyro5.api.Proxy(args.uri) as proxy:
            proxy._pyroTimeout = args.timeout
            answer = proxy.ping()
    except (Pyro5.errors.PyroError, OSError) as exc:
        print(f"farm ping: {args.uri} did not answer: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    if not args.quiet:
        print(f"{args.uri}: {answer}")
    return 0


def cmd_status(args) -> int:
    from control_pc.status import print_status

    if args.tls:
        from microtac_farm.node.security import enable_tls

        enable_tls(args.tls, "controller")
    return print_status(args.ns[0], args.ns[1], watch=args.watch, wait_s=args.wait,
                        serializer=args.serializer)


def cmd_paths(args) -> int:
    from pathlib import Path

    from microtac_farm import resources

    root = resources.data_root()
    if args.root:
        print(root)
        return 0
    print(f"data root   {root}  ({resources.data_source()}; set ${resources.ENV} to use another)")
    for folder in resources.FOLDERS:
        print(f"{folder:<11} {root / folder}")
    print(f"outputs     {Path.cwd() / 'outputs'}  (the working folder's; --out to change)")
    return 0


def cmd_demo(args) -> int:
    from control_pc.embedded import run_demo
    from microtac_farm import resources

    configs = resources.user_path(args.configs) if args.configs else None
    return run_demo(duration_s=args.duration, configs_dir=configs, ns_port=args.ns_port,
                    base_port=args.base_port, out_root=args.out, live=not args.quiet, view=args.view)


def cmd_view(args) -> int:
    from control_pc.view.open import open_recording

    return open_recording(args.run_folder, web=args.web, web_port=args.port, grpc_port=args.grpc_port)


#: Commands a sensor node's install runs (numpy, OpenCV, Pyro5, ONNX Runtime): their parser alone is
#: built for them, so a node imports neither the control PC's nor the learning code.
NODE_COMMANDS = ("ns", "sensor", "status", "paths", "ping")


def build_parser(full: bool = True) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="farm", description="microTac sensor farm and control PC",
                                epilog="examples:\n  farm demo --duration 20\n"
                                       "  farm run exp1 --rig lockstep --trials 1 --masses 300"
                                       " --inputs step\n"
                                       "  farm <command> --help   # each command's options and examples")
    p.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING (default INFO)")
    sub = p.add_subparsers(dest="command", required=True)

    ns = sub.add_parser("ns", help="run a Pyro5 name server")
    ns.add_argument("--host", default="127.0.0.1", help="address to listen on (never 0.0.0.0)")
    ns.add_argument("--port", type=int, default=9090, help="port to listen on")
    ns.add_argument("--broadcast", action="store_true", help="also answer broadcast lookups")
    ns.add_argument("--tls", metavar="DIR", help="mutual TLS with ns.crt from `farm certs DIR`")
    ns.set_defaults(func=cmd_ns)

    s = sub.add_parser("sensor", help="run one sensor node (a Pyro5 daemon)")
    s.add_argument("--config", required=True, help="configs/sensors/<finger>.yaml")
    s.add_argument("--host", help="override node.host")
    s.add_argument("--port", type=int, help="override node.port")
    s.add_argument("--ns-host", help="override node.name_server.host")
    s.add_argument("--ns-port", type=int, help="override node.name_server.port")
    s.add_argument("--tls", metavar="DIR", help="override node.tls_dir: mutual TLS with <finger>.crt"
                                                " from `farm certs DIR`")
    s.add_argument("--set", action="append", type=_set_pair, metavar="KEY=VALUE",
                   help="override any config key, e.g. source.rate_hz=30 (repeatable)")
    s.add_argument("--standby", action="store_true",
                   help="load everything, bind nothing, serve once a line 'go' arrives on stdin"
                        " (a supervisor's ready replacement)")
    s.add_argument("--ready-fd", type=int, metavar="FD",
                   help="with --standby: write 'ready' to this open file descriptor once loaded")
    s.set_defaults(func=cmd_sensor)

    pg = sub.add_parser("ping", help="health check: does the node, world or name server at URI answer?")
    pg.add_argument("uri", nargs="?", help="e.g. PYRO:microtac.sensor.index@10.0.0.12:9102 or"
                                           " PYRO:Pyro.NameServer@HOST:9090")
    pg.add_argument("--config", help="instead of a URI: the node a sensor config describes")
    pg.add_argument("--timeout", type=float, default=2.0, help="seconds (default 2)")
    pg.add_argument("--quiet", action="store_true", help="no output: the exit status says it (0: it answers)")
    pg.add_argument("--tls", metavar="DIR", help="mutual TLS with a certificate from `farm certs DIR`")
    pg.add_argument("--tls-as", default="controller",
                    help="whose certificate in DIR (default controller; a node's own: its finger)")
    pg.set_defaults(func=cmd_ping)

    st = sub.add_parser("status", help="print finger, address, rate, age, SSIM and forces")
    st.add_argument("--ns", type=_host_port, default="127.0.0.1:9090", metavar="HOST:PORT",
                    help="the farm's name server")
    st.add_argument("--watch", action="store_true", help="refresh until Ctrl-C")
    st.add_argument("--wait", type=float, default=1.5, help="seconds to measure before printing")
    st.add_argument("--serializer", default="msgpack", help="Pyro5 serializer (msgpack, serpent, json)")
    st.add_argument("--tls", metavar="DIR", help="mutual TLS as the controller (`farm certs DIR`)")
    st.set_defaults(func=cmd_status)

    pa = sub.add_parser("paths", help="where the configs, weights and recordings are found")
    pa.add_argument("--root", action="store_true", help="print only the data root (for scripts)")
    pa.set_defaults(func=cmd_paths)
    if not full:
        return _with_help_layout(p, sub)

    # the twin's and the data collection's commands live beside their code
    from control_pc import bench as bench_commands
    from control_pc import certs as certs_commands
    from control_pc import rig_check
    from control_pc.experiments import runner as experiment_commands
    from control_pc.experiments import sweep as sweep_commands
    from control_pc.replay import replay as replay_commands
    from microtac_farm.learning import commands as learning_commands
    from microtac_farm.sim.collection import commands as collection_commands
    from microtac_farm.sim.twin import commands as twin_commands
    from microtac_farm.sim.world import commands as world_commands

    for module in (collection_commands, twin_commands, learning_commands, world_commands,
                   experiment_commands, sweep_commands, replay_commands, bench_commands, certs_commands,
                   rig_check):
        module.register(sub)
    from control_pc.hardware import commands as hand_commands

    hand_commands.register(sub)

    d = sub.add_parser("demo", help="embedded default: name server + five replay nodes + client")
    d.add_argument("--duration", type=float, default=20.0, help="seconds to run (0: until Ctrl-C)")
    d.add_argument("--configs", default=None, help="folder of sensor configs (default configs/sensors)")
    d.add_argument("--ns-port", type=int, default=9090, help="the name server's port")
    d.add_argument("--base-port", type=int, default=9101, help="the first node's port (the others follow)")
    d.add_argument("--out", default="outputs", help="where the run folder is written")
    d.add_argument("--quiet", action="store_true", help="no live table, only the summary")
    d.add_argument("--view", nargs="?", const="spawn", default=None, choices=["spawn", "web", "rrd"],
                   help="stream the fingertips' images, forces and SSIM to Rerun (needs .[view]); every"
                        " mode keeps view.rrd in the run folder")
    d.set_defaults(func=cmd_demo)

    v = sub.add_parser("view", help="open a run's live-view recording (view.rrd) in Rerun")
    v.add_argument("run_folder", help="a run folder written with --view (or a .rrd file)")
    v.add_argument("--web", action="store_true", help="serve the web viewer instead of the native one")
    v.add_argument("--port", type=int, default=9090, help="with --web: the web viewer's HTTP port")
    v.add_argument("--grpc-port", type=int, default=0,
                   help="with --web: the port the recording is served on (0: a free one)")
    v.set_defaults(func=cmd_view)

    return _with_help_layout(p, sub)


def _with_help_layout(p: argparse.ArgumentParser, sub) -> argparse.ArgumentParser:
    """Every command's help shows its options' defaults and ends with its examples."""
    from microtac_farm.helpformat import HelpFormatter

    p.formatter_class = HelpFormatter
    for name, parser in sub.choices.items():
        parser.formatter_class = HelpFormatter
        if not parser.epilog and name in EXAMPLES:
            parser.epilog = EXAMPLES[name]
    return p


#: each subcommand's examples, shown at the end of its help (where its module gives none)
EXAMPLES = {
    "ns": "example:\n  farm ns --host 127.0.0.1 --port 9090",
    "sensor": "examples:\n  farm sensor --config configs/sensors/index.yaml\n"
              "  farm sensor --config configs/sensors/index.yaml --set source.rate_hz=30",
    "status": "examples:\n  farm status --ns 127.0.0.1:9090\n  farm status --watch",
    "demo": "examples:\n  farm demo --duration 20\n"
            "  farm demo --duration 0 --view   # until Ctrl-C, watched in Rerun",
    "view": "examples:\n  farm view outputs/exp1/20250101-120000\n"
            "  farm view outputs/exp1/20250101-120000 --web --port 9091",
    "collect": "example:\n  farm collect --sensor index --n 3000 --out collections/index",
    "datasets": "examples:\n  farm datasets --out datasets\n"
                "  farm datasets --out datasets --sensors index --train 200 --val 50 --test 50",
    "twin-check": "example:\n  farm twin-check",
    "twin-record": "example:\n  farm twin-record --out recordings",
    "world": "example:\n  farm world --port 9110 --ns-port 9090 --object cup",
    "paths": "examples:\n  farm paths\n  farm paths --root",
    "bench": "examples:\n  farm bench\n  farm bench --duration 20 --speed 0.5",
    "certs": "example:\n  farm certs certs/   # a CA and a certificate for each node, the name server"
             " and the controller",
    "ping": "examples:\n  farm ping PYRO:microtac.sensor.index@10.0.0.12:9102\n"
            "  farm ping --config configs/sensors/rig/index.yaml --quiet",
    "rig-check": "examples:\n"
                 "  farm rig-check --ns 10.0.0.1:9090 --hand softhand:/dev/ttyUSB0 --arm ur5:10.0.0.2\n"
                 "  farm rig-check --hand mock --arm mock",
    "hand": "examples:\n  farm hand /dev/ttyUSB0          # what the SoftHand reports\n"
            "  farm hand /dev/ttyUSB0 --json",
}


def _command(argv: list[str]) -> Optional[str]:
    """The subcommand's name: the first argument that is no option (nor --log-level's value)."""
    skip = False
    for arg in argv:
        if skip:
            skip = False
        elif arg == "--log-level":
            skip = True
        elif not arg.startswith("-"):
            return arg
    return None


def main(argv: Optional[list[str]] = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        parser = build_parser(full=_command(argv) not in NODE_COMMANDS)
    except ImportError as exc:  # a node's install: the control and learning extras are not there
        print(f"farm: only {', '.join(NODE_COMMANDS)} run on this install: the other commands need "
              f"the control and train extras (module {exc.name!r} is missing): "
              "pip install 'microtac-farm[control,train]'", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format=LOG_FORMAT)
    try:
        return args.func(args) or 0
    except FarmError as exc:
        logging.getLogger("farm").error("%s", exc)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
