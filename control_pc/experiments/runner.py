"""``farm run exp1|exp2|exp3``: build the rig, run the trials, write the run folder.

Rigs:

- ``embedded`` (default): everything started here as separate processes, as on the rig: a name
  server, the world service, five sensor nodes rendering the world live with the twin and running
  the shipped models, the farm client, the control loop at 60 Hz on the mock hand and arm. A
  process that dies is restarted (a node by its loaded standby, at once); a trial a death stopped
  is abandoned, and a death past ``--max-restarts`` ends the run in one line with the summary of
  the trials that finished (docs/reliability.md).
- ``lockstep``: the same world, fingertips (the nodes' pipeline and models, in-process) and loop
  on the simulated clock.
- ``--farm HOST:PORT``: an existing farm; with ``--hand`` / ``--arm`` real hardware
  (``softhand:/dev/ttyUSB0``, ``ur5:10.0.0.2``) and a person at the console as the experimenter,
  otherwise the world service registered in that name server.

Configs, gains and the shipped models come from the data root (``microtac_farm.resources``). Every
run writes ``outputs/<exp>/<timestamp>/`` under the working folder: ``config.json``, ``log.txt``,
``ticks.csv`` (every control tick, flushed as written), ``trials.jsonl`` (each trial's metrics as it
ends), and at the end ``summary.json``, ``summary.md`` and the plots.

A trial passes, fails, or is not judged (``passed``: true, false, null) when what became of the
object is not known (the real rig, no answer at the console): it never counts as passed. The exit
status is 0 when every trial passed, 1 when one failed, 3 when none failed but one was not judged.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import signal
import threading
import time
from pathlib import Path
from typing import Optional

from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from control_pc.control.loop import LoopConfig
from control_pc.controllers import load_gains
from control_pc.experiments import procedures as proc
from control_pc.experiments.config import load_experiment_config
from control_pc.experiments.progress import StaleDigest, start_line, verdict_line
from control_pc.experiments.recording import TickLog
from control_pc.experiments.rig import (
    ConsoleExperimenter,
    LiveExperimentRig,
    LockstepExperimentRig,
)
from control_pc.experiments.summary import finite, summarise_run, timing_warning, write_summary
from microtac_farm import FINGERS, resources
from microtac_farm.common.errors import ConfigError, FarmError
from microtac_farm.common.runs import run_folder
from microtac_farm.sim.world.experimenter import WorldExperimenter

log = logging.getLogger(__name__)


def _weights_overrides(runtime: str) -> dict:
    return {f: {"model": dataclasses.asdict(_model_config(f, runtime))} for f in FINGERS}


class _Embedded:
    """Name server + world + five live nodes + farm, all local and supervised (a child that dies
    is started again, ``RestartPolicy``; each node has a loaded standby that takes over at once);
    closes them all, also when the start-up fails or is interrupted."""

    def __init__(self, folder: Path, runtime: str, oracle: bool = False, speed: float = 1.0,
                 rate_hz: float = 60.0, max_restarts: int = 5):
        from control_pc.launcher import LocalFarm, RestartPolicy, free_port

        self.farm = None
        self.local = LocalFarm(ns_port=free_port(), log_dir=folder / "processes",
                               supervise=RestartPolicy(max_restarts=max_restarts, standby_nodes=True))
        try:
            self._start(runtime, oracle, speed, rate_hz, free_port)
        except BaseException:
            self.close()
            raise

    def _start(self, runtime: str, oracle: bool, speed: float, rate_hz: float, free_port) -> None:
        from control_pc.farm.client import SensorFarm
        from control_pc.hardware.mock import mock_rig
        from control_pc.launcher import free_port
        from microtac_farm.sim.world.service import WorldClient, find_world

        self.local.start_name_server()
        # on a slowed clock the world advances `speed` simulated seconds a second and the cameras
        # take rate_hz frames per simulated second: rate_hz * speed per wall-clock second
        self.local.start_world(free_port(), extra=["--speed", repr(float(speed))])
        models = {} if oracle else _weights_overrides(runtime)
        self.node_uris = {}
        for f in FINGERS:
            port = free_port()
            overrides = {"source.world.ns_port": self.local.ns_port,
                         "source.rate_hz": float(rate_hz) * float(speed)}
            if f in models:
                overrides["model"] = models[f]["model"]
            config = resources.data_path("configs", "sensors", "live", f"{f}.yaml")
            self.local.start_node(str(config), port=port, finger=f, wait=False, overrides=overrides)
            self.node_uris[f] = f"PYRO:microtac.sensor.{f}@127.0.0.1:{port}"
        self.control_token = self.local.control_token
        self.farm = SensorFarm("127.0.0.1", self.local.ns_port, stale_after_s=0.1 / speed,
                               pinned_uris=self.node_uris).start()
        if not self.farm.wait_for(FINGERS, timeout_s=90):
            raise FarmError("the five sensor nodes did not all start: " + "; ".join(
                f"{s.finger}: {s.reason}" for s in self.farm.status()))
        # the standbys load at a lower priority, and the trials wait for them: five loading take
        # seconds of CPU that the first trial's nodes and loop would otherwise go without
        self.local.start_standbys()
        t0 = time.monotonic()
        ready = self.local.wait_standbys(timeout_s=90)
        log.info("%d of %d standby nodes loaded in %.1f s", ready, len(FINGERS), time.monotonic() - t0)
        self.world = WorldClient(find_world("127.0.0.1", self.local.ns_port), token=self.control_token)
        # one state call serves a tick's hand and arm queries (3 world calls a tick, not 5)
        self.hand, self.arm = mock_rig(self.world, state_max_age_s=0.005)

    def interrupt(self, grace_s: float = 1.5) -> None:
        """Ctrl-C: every process started here is told to stop at once, and what has not stopped
        within ``grace_s`` is killed (its name server dies with it: nothing to unregister from)."""
        self.local.stop_all(grace_s)

    @property
    def events(self) -> list:
        return self.local.events

    def recovered(self, timeout_s: float = 60.0) -> bool:
        """Wait until every service that died is back (True) or one's restarts are spent (False)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.local.failed:
                return False
            if all(e.up_at_s is not None for e in self.local.events):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        if self.farm is not None:
            _quietly("the farm client", self.farm.close)
        self.local.close()  # never raises


def _quietly(what: str, close) -> None:
    """Close ``what`` in a ``finally``: whatever it raises is one line in the log, never an error
    that hides the one being handled or leaves the rest unclosed."""
    try:
        close()
    except Exception as exc:  # noqa: BLE001 - cleanup must go on whatever this part raises
        log.error("closing %s: %s: %s", what, type(exc).__name__, exc)


class RunEnded(FarmError):
    """A trial failed and the run cannot go on (a service died for good, or another error)."""


def build_rig(args, folder: Path, ticklog: TickLog, recording=None):
    loop_cfg = LoopConfig(rate_hz=args.rate_hz, max_reading_age_s=args.max_age_ms / 1000.0)
    if args.rig == "lockstep":
        from control_pc.control.lockstep import LockstepFingertips, LockstepRig, sensor_configs
        from microtac_farm.sim.world.api import WorldAPI
        from microtac_farm.sim.world.params import load_world_params
        from microtac_farm.sim.world.world import World

        api = WorldAPI(World(load_world_params(args.world_config)))
        live = sensor_configs(resources.data_path("configs", "sensors", "live"))
        configs = None if args.oracle else with_shipped_models(live, args.runtime)
        tips = LockstepFingertips(api, configs=configs, oracle=args.oracle,
                                  processing=live["index"].processing,
                                  latency_ticks=latency_ticks(args.latency_ms, args.rate_hz),
                                  oracle_noise_n=args.oracle_noise_mn / 1000.0)
        experimenter = WorldExperimenter(api)
        ticklog.experimenter = experimenter
        from control_pc.experiments.rig import Idle

        inner = LockstepRig(api, tips, Idle(), loop_cfg, on_tick=ticklog)
        return LockstepExperimentRig(inner, experimenter), None
    if args.farm is None:
        speed = args.speed
        emb = _Embedded(folder, args.runtime, oracle=args.oracle, speed=speed, rate_hz=args.rate_hz,
                        max_restarts=args.max_restarts)
        experimenter = WorldExperimenter(emb.world)
        ticklog.experimenter = experimenter
        ticklog.time_scale = speed
        # the loop ticks rate_hz times a simulated second, and refuses readings by their age in
        # simulated time: on the wall clock both are stretched by 1 / speed
        wall_cfg = dataclasses.replace(loop_cfg, rate_hz=args.rate_hz * speed,
                                       max_reading_age_s=loop_cfg.max_reading_age_s / speed)
        hand, arm = recording.wrap(emb.hand, emb.arm) if recording else (emb.hand, emb.arm)
        rig = LiveExperimentRig(emb.farm, hand, arm, experimenter, wall_cfg, ticklog, emb.node_uris,
                                time_scale=speed, control_token=emb.control_token)
        return rig, emb
    # an existing farm
    from control_pc.farm.client import SensorFarm

    host, _, port = args.farm.rpartition(":")
    if args.tls:
        from microtac_farm.node.security import enable_tls

        enable_tls(args.tls, "controller")
    pinned = None
    if args.pin:
        from control_pc.farm.client import uris_from_configs

        pinned = uris_from_configs(args.pin)
    farm = SensorFarm(host, int(port), stale_after_s=0.1, pinned_uris=pinned).start()
    if not farm.wait_for(FINGERS, timeout_s=30):
        raise FarmError(f"the farm at {args.farm} did not deliver all five fingers within 30 s")
    hand, arm, experimenter = _hardware(args, host, int(port))
    ticklog.experimenter = experimenter
    if recording:
        hand, arm = recording.wrap(hand, arm)
    rig = LiveExperimentRig(farm, hand, arm, experimenter, loop_cfg, ticklog)

    class _Farm:
        def close(self):
            farm.close()
            hand.close()
            arm.close()

    return rig, _Farm()


def _speed(args) -> float:
    """The embedded default's time scale: as asked, or 1 on 2 cores or more and 0.5 on one. The
    lock-step rig has its own clock and a live farm or the real rig runs in real time: 1."""
    if args.rig == "lockstep" or args.farm is not None:
        if args.speed not in (None, 1.0):
            raise ConfigError("--speed slows the embedded default's own world, cameras and loop together;"
                              " the lock-step rig has its own clock, and a live farm or the real rig"
                              " runs in real time")
        return 1.0
    if args.speed is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        speed = 1.0 if cores >= 2 else 0.5  # measured on 2 cores: docs/performance.md
        log.info("embedded default on %d cores: world, cameras and loop at %gx real time%s", cores, speed,
                 "" if speed == 1 else " (--speed 1 for real time)")
        return speed
    if not 0 < args.speed <= 1:
        raise ConfigError(f"--speed must be in (0, 1] (simulated seconds per wall-clock second), got"
                          f" {args.speed:g}")
    return float(args.speed)


def latency_ticks(latency_ms: Optional[float], rate_hz: float) -> int:
    """``--latency-ms`` as whole control ticks (the lock-step rig delivers readings on ticks).

    Unset, one tick: a frame is taken, processed, and read at the loop's next tick at the soonest,
    as on the rig and the embedded default (whose readings are 18 ms old at p50). 0 is the ideal."""
    if latency_ms is None:
        return 1
    if latency_ms < 0:
        raise FarmError(f"--latency-ms must be >= 0, got {latency_ms:g}")
    return int(round(latency_ms / 1000.0 * rate_hz))


def with_shipped_models(configs: dict, runtime: str) -> dict:
    """Each fingertip's sensor config with its shipped model (``weights/<finger>/model.pt``)."""
    return {f: dataclasses.replace(c, model=_model_config(f, runtime)) for f, c in configs.items()}


def _model_config(finger: str, runtime: str):
    from microtac_farm.node.config import ModelConfig

    weights = resources.data_path("weights", finger, "model.pt")
    if not weights.is_file():
        raise FarmError(f"no shipped model for '{finger}' ({weights}); the experiments need the fingertips'"
                        " force predictions")
    return ModelConfig(weights=str(weights), runtime=runtime)


def _hardware(args, ns_host: str, ns_port: int):
    if args.hand is None and args.arm is None:
        from control_pc.hardware.mock import MockArm, MockHand
        from microtac_farm.sim.world.service import WorldClient, find_world

        world = WorldClient(find_world(ns_host, ns_port))
        return MockHand(world), MockArm(world), WorldExperimenter(world)
    if args.hand is None or args.arm is None:
        raise ConfigError("give both --hand and --arm for the real rig (or neither for the simulated world)")
    from control_pc.hardware.softhand import SoftHand, SoftHandConfig
    from control_pc.hardware.ur5 import UR5Arm, UR5Config

    kind, _, where = args.hand.partition(":")
    if kind != "softhand" or not where:
        raise ConfigError(f"--hand {args.hand!r}: expected softhand:<serial port>")
    akind, _, ip = args.arm.partition(":")
    if akind != "ur5" or not ip:
        raise ConfigError(f"--arm {args.arm!r}: expected ur5:<ip>")
    return SoftHand(SoftHandConfig(port=where)), UR5Arm(UR5Config(ip=ip)), ConsoleExperimenter()


def _exp_overrides(args) -> dict:
    out = {"trials": args.trials, "seed": args.seed}
    if args.exp == "exp1":
        out.update(masses_g=args.masses, inputs=args.inputs, step_duration_s=args.step_duration,
                   ramp_duration_s=args.ramp_duration)
    elif args.exp == "exp2":
        out.update(mass_g=args.masses[0] if args.masses else None, gamma_deg=args.rotation)
    elif args.exp == "exp3" and args.path:
        out.update(path_mm=json.loads(args.path))
    if args.no_baselines:
        out["baselines"] = False
    return out


def run_experiment(args) -> int:
    if args.oracle and (args.rig != "lockstep" or args.farm):
        raise ConfigError("--oracle (true forces instead of the models') needs --rig lockstep: sensor nodes"
                          " only report what their models predict")
    if args.oracle_noise_mn and not args.oracle:
        raise ConfigError("--oracle-noise-mn is noise on the true forces: it needs --oracle")
    if args.oracle_noise_mn < 0:
        raise ConfigError(f"--oracle-noise-mn must be >= 0, got {args.oracle_noise_mn}")
    args.speed = _speed(args)
    if args.max_restarts < 0:
        raise ConfigError(f"--max-restarts must be >= 0, got {args.max_restarts}")
    if args.record and args.rig == "lockstep" and not args.farm:
        raise ConfigError("--record keeps the frames the sensor nodes processed; the lock-step rig runs no"
                          " nodes: record on the embedded default or a farm (--farm)")
    if args.latency_ms and (args.rig != "lockstep" or args.farm):
        raise ConfigError("--latency-ms delays the lock-step rig's readings; a live farm has its own latency"
                          " (each reading's age is in the tick log)")
    for name in ("config", "gains", "world_config"):  # the working folder's, else the data root's
        if getattr(args, name):
            setattr(args, name, str(resources.user_path(getattr(args, name))))
    cfg = load_experiment_config(args.exp, args.config, _exp_overrides(args), sources=_OVERRIDE_FLAGS)
    gains = load_gains(args.gains)
    folder = run_folder(args.out, args.exp)
    handler = logging.FileHandler(folder / "log.txt")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s"))
    logging.getLogger().addHandler(handler)
    (folder / "config.json").write_text(json.dumps(
        {"experiment": args.exp, "config": dataclasses.asdict(cfg), "gains": dataclasses.asdict(gains),
         "data_root": str(resources.data_root()),
         "rig": args.rig if args.farm is None else f"farm {args.farm}", "hand": args.hand, "arm": args.arm,
         "oracle": args.oracle, "oracle_noise_mn": args.oracle_noise_mn, "runtime": args.runtime,
         "rate_hz": args.rate_hz,
         "max_reading_age_ms": args.max_age_ms,
         "speed": args.speed,
         "lockstep_latency_ticks": (latency_ticks(args.latency_ms, args.rate_hz)
                                    if args.rig == "lockstep" else None)}, indent=2, default=str))
    plan = _plan(args.exp, cfg)
    rig_name = args.rig if args.farm is None else f"farm {args.farm}"
    print(start_line(args.exp, plan, cfg, rig_name, args.speed))
    print(f"{args.exp}: writing {folder}/")
    ticklog = TickLog(folder / "ticks.csv")
    rig = owner = recording = view = None
    results: list[dict] = []
    abandoned: list[dict] = []
    trial_starts: list[tuple[float, str]] = []
    ended: Optional[str] = None
    t0 = time.monotonic()
    trial_start = {"t": 0.0}
    digest = StaleDigest(lambda: (ticklog.trial, _since(rig, trial_start["t"])),
                         note=_clock_note(args.speed, args.max_age_ms))
    loop_log = logging.getLogger("control_pc.control.loop")
    loop_log.addFilter(digest)
    interrupted = rig_closed = False
    restore = interrupts_raise()
    try:
        if args.record:
            from control_pc.replay.record import RunRecording, save_references

            clock = (lambda: args.speed * time.monotonic()) if args.speed != 1 else time.monotonic
            recording = RunRecording(folder, clock)
        rig, owner = build_rig(args, folder, ticklog, recording)
        if recording:
            recording.start_frames(rig.sensor_uris())
            rig.on_references = lambda refs: save_references(recording.folder, ticklog.trial, refs)
        if args.view:
            from control_pc.view import attach_run_view

            ns = None
            if args.farm is not None:
                host, _, port = args.farm.rpartition(":")
                ns = (host, int(port))
            view = attach_run_view(args.view, folder, args.exp, ticklog, rig, owner,
                                   image_hz=args.view_image_hz, ns=ns)
        warned = None
        with open(folder / "trials.jsonl", "a") as trials_out, logging_redirect_tqdm():
            bar = tqdm(plan, desc=args.exp, unit="trial", dynamic_ncols=True)
            for name, run in bar:
                bar.set_postfix_str(name)
                trial_starts.append((time.monotonic(), name))
                trial_start["t"] = rig.now()
                try:
                    result = run(rig, ticklog, cfg, gains)
                except FarmError as exc:
                    # abandoned if a death stopped it and all is back; RunEnded if it cannot go on
                    why = _after_failure(owner, rig, name, exc, t0, trial_starts[-1][0])
                    abandoned.append({"trial": name, "abandoned": why})
                    trials_out.write(json.dumps(abandoned[-1]) + "\n")
                    tqdm.write(f"  {name}: abandoned ({why})")
                    continue
                finally:
                    digest.flush()
                results.append(result)
                trials_out.write(strict_json(result) + "\n")
                trials_out.flush()
                tqdm.write(_one_line(result))
                if not warned:  # said after the first trial that shows it, not only at the end
                    warned = timing_warning(rig.loop.timer.stats(), ticklog.timing(),
                                            _deaths(owner, t0, trial_starts))
                    if warned:
                        log.warning("%s", warned)
    except RunEnded as exc:
        ended = str(exc)
    except KeyboardInterrupt:
        interrupted, since = True, time.monotonic()
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut the clean-up short
        if rig is not None:
            rig.loop.halt()
            # the loop ends its tick and stops the arm while the world still answers
            _quietly("the experiment rig", rig.close)
            rig_closed = True
        if hasattr(owner, "interrupt"):  # every child stops within moments, not one after another
            owner.interrupt(grace_s=max(0.3, 1.5 - (time.monotonic() - since)))
        print(f"\ninterrupted: stopping the rig; the summary covers the {len(results)} finished trials",
              flush=True)
    finally:
        digest.flush()
        loop_log.removeFilter(digest)
        if rig is not None and not rig_closed:
            _quietly("the experiment rig", rig.close)
        if recording is not None:
            def close_recording() -> None:
                kept = recording.close()
                print(f"recorded {sum(k['frames'] for k in kept['frames'].values())} frames and"
                      f" {kept['commands']} commands in {recording.folder}/")

            _quietly("the recording", close_recording)
        if owner is not None:
            _quietly("the farm", owner.close)
        if view is not None:
            _quietly("the live view", view.close)
        _quietly("the tick log", ticklog.close)
        logging.getLogger().removeHandler(handler)
        handler.close()
        restore()
    summary = summarise_run(args.exp, cfg, results, wall_s=time.monotonic() - t0,
                            loop_stats=rig.loop.timer.stats() if rig is not None else {},
                            readings=ticklog.timing(), services=_deaths(owner, t0, trial_starts),
                            abandoned=abandoned, ended=ended)
    status = 130 if interrupted else (EXIT_ENDED if ended else exit_status(summary))
    last = verdict_line(results, len(plan), interrupted, status, ended)
    summary["interrupted"] = interrupted
    summary["planned_trials"] = len(plan)
    summary["verdict"] = last
    write_summary(folder, summary)
    from control_pc.experiments.plots import plot_run

    if results:
        finished = {r["trial"] for r in results}
        failed = {r["trial"] for r in results if r.get("passed") is False}
        for png in plot_run(args.exp, folder / "ticks.csv", folder, trials=finished, failed=failed):
            print(f"  plot {png}")
    print((folder / "summary.md").read_text())
    extra = ", view.rrd" if view is not None else ""
    print(f"wrote {folder}/ (config.json, log.txt, ticks.csv, trials.jsonl, summary.json, summary.md,"
          f" plots{extra})")
    if view is not None:
        print(f"  farm view {folder}   # the live view's recording")
    print(last)
    return status


#: the experiment config's keys the command line sets, and the flag that sets each
_OVERRIDE_FLAGS = {"trials": "--trials", "seed": "--seed", "masses_g": "--masses", "mass_g": "--masses",
                   "inputs": "--inputs", "step_duration_s": "--step-duration",
                   "ramp_duration_s": "--ramp-duration", "gamma_deg": "--rotation", "path_mm": "--path",
                   "baselines": "--no-baselines"}


def _clock_note(speed: float, max_age_ms: float) -> str:
    if speed == 1:
        return ""
    return (f" (ages on the wall clock: at {speed:g}x the {max_age_ms:g} ms limit is"
            f" {max_age_ms / speed:g} ms)")


def _since(rig, start_s: float) -> float:
    try:
        return rig.now() - start_s if rig is not None else float("nan")
    except Exception:  # noqa: BLE001 - a clock read for a log line must never stop the run
        return float("nan")


def interrupts_raise():
    """SIGTERM to the run ends it as Ctrl-C does (KeyboardInterrupt in the main thread: the finished
    trials are summarised, every child stopped). Returns what restores the previous handlers."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def _raise(signum, _frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGTERM, _raise)
    signal.signal(signal.SIGINT, signal.default_int_handler)

    def restore():
        for s, h in before.items():
            signal.signal(s, h)

    return restore


def strict_json(value) -> str:
    """JSON that strict parsers accept: NaN and infinities become null."""
    return json.dumps(finite(value), allow_nan=False, default=_plain)

#: ``farm run``'s exit status: every trial passed / one failed / none failed but one was not judged
EXIT_PASSED, EXIT_FAILED, EXIT_NOT_JUDGED = 0, 1, 3
#: ... and the run ended before its plan's end (a service died past its restarts, or another error)
EXIT_ENDED = 4


def exit_status(summary: dict) -> int:
    """0 when every trial passed, 1 when one failed, 3 when none failed but one was not judged (its
    outcome not known): a run with an unjudged trial never exits 0."""
    if summary.get("passed"):
        return EXIT_PASSED
    if summary.get("failed_trials", 0) or not summary.get("not_judged_trials", 0):
        return EXIT_FAILED
    return EXIT_NOT_JUDGED


def _deaths(owner, t0_s: float, trial_starts: list) -> list[str]:
    """Each supervised service's death as a sentence, with the trial it happened in."""
    out = []
    for event in getattr(owner, "events", None) or []:
        during = [name for start, name in trial_starts if start <= event.died_at_s]
        out.append(event.describe(t0_s) + (f" during trial {during[-1]}" if during else " before the trials"))
    return out


def _after_failure(owner, rig, trial: str, exc: FarmError, t0_s: float, trial_start_s: float) -> str:
    """A trial stopped on ``exc``. If a supervised service died during it and all are back, the
    trial is abandoned and the run goes on (returns why); otherwise ``RunEnded`` with one line."""
    def deaths() -> list:
        return [e for e in getattr(owner, "events", None) or [] if e.died_at_s >= trial_start_s - 1.0]

    events = deaths()
    deadline = time.monotonic() + 2.0  # the supervisor looks every 20 ms; the error may come first
    while not events and hasattr(owner, "events") and time.monotonic() < deadline:
        time.sleep(0.05)
        events = deaths()
    if not events:
        raise RunEnded(f"trial {trial}: {exc}") from exc
    if not owner.recovered():
        spent = [e.describe(t0_s) for e in owner.events if e.attempt == 0 or e.up_at_s is None]
        raise RunEnded(f"trial {trial} stopped: " + "; ".join(spent or [str(exc)])) from exc
    rig.resume()
    return events[-1].describe(t0_s)


def _plain(v):
    if hasattr(v, "item"):
        return v.item()
    return str(v)


def _one_line(r: dict) -> str:
    keys = [k for k in ("settling_time_s", "max_error_during_input_n_per_s", "settling_time_true_s",
                        "max_error_during_input_true_n_per_s", "max_grasp_force_true_n",
                        "crush_force_n", "dropped", "crushed", "waypoints_reached", "followed_path",
                        "release_sensed_s") if k in r]
    parts = []
    for k in keys:
        v = r[k]
        if v is None and k in ("dropped", "crushed", "followed_path"):
            parts.append(f"{k}=not known")
        else:
            parts.append(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}")
    if "passed" in r:
        parts.append(proc.verdict_text(r["passed"]))
    return f"  {r['trial']}: " + ", ".join(parts)


def _plan(exp: str, cfg) -> list:
    plan = []
    if exp == "exp1":
        for kind in cfg.inputs:
            for mass in cfg.masses_g:
                for i in range(cfg.trials):
                    def trial(rig, tl, c, g, k=kind, ms=mass, i=i):
                        return proc.exp1_trial(rig, tl, c, g, ms, k, i)

                    plan.append((f"{kind}-{mass:g}g-{i + 1}", trial))
        if cfg.baselines:
            plan.append(("constant-2N-empty", lambda rig, tl, c, g: proc.exp1_baseline_constant(
                rig, tl, c, g, 2.0, None, 0.0, "baseline-constant-2N-empty")))
            plan.append(("constant-hold-300g", lambda rig, tl, c, g: proc.exp1_baseline_constant(
                rig, tl, c, g, 6.0, None, 300.0, "baseline-constant-6N-300g")))
    elif exp == "exp2":
        for i in range(cfg.trials):
            plan.append((f"pour-{i + 1}", lambda rig, tl, c, g, i=i: proc.exp2_trial(rig, tl, c, g, i)))
        if cfg.baselines:
            for i in range(cfg.baseline_trials):
                plan.append((f"pour-unscaled-{i + 1}",
                             lambda rig, tl, c, g, i=i: proc.exp2_trial(rig, tl, c, g, i, scaling=False)))
    else:
        for i in range(cfg.trials):
            plan.append((f"lead-{i + 1}", lambda rig, tl, c, g, i=i: proc.exp3_trial(rig, tl, c, g, i)))
        if cfg.baselines:
            plan.append(("lead-constant-gain",
                         lambda rig, tl, c, g: proc.exp3_trial(rig, tl, c, g, 0, "constant")))
    return plan


RUN_EXAMPLES = """examples:
  farm run exp1 --rig lockstep --trials 1 --masses 300 --inputs step   # one quick trial, simulated clock
  farm run exp1 --view                  # the embedded default, watched live in Rerun (needs .[view])"""


def register(subparsers) -> None:
    from microtac_farm.helpformat import HelpFormatter

    r = subparsers.add_parser("run", help="run one of the paper's experiments (exp1, exp2, exp3)",
                              formatter_class=HelpFormatter, epilog=RUN_EXAMPLES,
                              description="Run one of the paper's experiments and write its run folder"
                                          " (outputs/<exp>/<timestamp>/). Exit status: 0 when every"
                                          " trial met the paper's criteria, 1 when one missed, 130 when"
                                          " interrupted (Ctrl-C or SIGTERM: the finished trials are"
                                          " summarised), 2 for bad input.")
    r.add_argument("exp", choices=["exp1", "exp2", "exp3"], help="which experiment")
    r.add_argument("--rig", choices=["embedded", "lockstep"], default="embedded",
                   help="embedded: all processes started here, real time; lockstep: in-process,"
                        " simulated time")
    r.add_argument("--farm", default=None, metavar="HOST:PORT",
                   help="use the farm of this name server instead")
    r.add_argument("--hand", default=None, help="real hand, e.g. softhand:/dev/ttyUSB0 (with --farm)")
    r.add_argument("--arm", default=None, help="real arm, e.g. ur5:10.0.0.2 (with --farm)")
    r.add_argument("--config", default=None,
                   help="experiment config (None: configs/experiments/<exp>.yaml)")
    r.add_argument("--gains", default=None, help="gains file (None: configs/gains.yaml)")
    r.add_argument("--world-config", default=None,
                   help="world parameters (lockstep; None: the built-in defaults)")
    r.add_argument("--trials", type=int, default=None,
                   help="trials per condition (None: the experiment config's; the paper: 5, 20, 1)")
    r.add_argument("--masses", type=float, nargs="+", default=None,
                   help="rice, grams (exp1; exp2 takes the first; None: the config's)")
    r.add_argument("--inputs", nargs="+", choices=["step", "ramp"], default=None,
                   help="exp1's inputs (None: both)")
    r.add_argument("--step-duration", type=float, default=None, help="exp1: seconds for a step (None: 0.8)")
    r.add_argument("--ramp-duration", type=float, default=None,
                   help="exp1: seconds for a ramp (None: 8; paper 7-9)")
    r.add_argument("--rotation", type=float, default=None, help="exp2: gamma in degrees (None: paper's 120)")
    r.add_argument("--path", default=None, help='exp3: waypoints in mm as JSON, e.g. "[[0,0,0],[100,0,0]]"')
    r.add_argument("--seed", type=int, default=None,
                   help="the first trial's seed; trial i uses seed + i (None: the config's)")
    r.add_argument("--no-baselines", action="store_true", help="leave out the baseline trials")
    r.add_argument("--oracle", action="store_true",
                   help="fingertips report the world's true forces instead of their models' (debugging)")
    r.add_argument("--oracle-noise-mn", type=float, default=0.0,
                   help="with --oracle: white noise of this sd (mN) on each fingertip's true forces,"
                        " frame to frame (how quiet must a sensor be?)")
    r.add_argument("--runtime", choices=["torch", "onnx"], default="onnx", help="how the models run")
    r.add_argument("--rate-hz", type=float, default=60.0, help="control rate (the camera rate)")
    r.add_argument("--max-age-ms", type=float, default=100.0,
                   help="older readings are refused (the hand holds, the arm stops); in the experiment's"
                        " time")
    r.add_argument("--latency-ms", type=float, default=None,
                   help="lockstep: readings reach the loop this late, in whole ticks (None: one"
                        " frame, 16.7 ms at 60 Hz, about the embedded default's p50; 0 = the ideal)")
    r.add_argument("--speed", type=float, default=None,
                   help="embedded default: simulated seconds per wall-clock second for the world, the"
                        " cameras and the loop together (1: real time). None: 1 with 2 cores or"
                        " more, else 0.5 (one core cannot keep five 60 Hz cameras, their models, the"
                        " world and the loop in real time)")
    r.add_argument("--view", nargs="?", const="spawn", default=None, choices=["spawn", "web", "rrd"],
                   help="stream the run to Rerun (needs .[view]): spawn a native viewer, serve the web"
                        " viewer on 127.0.0.1 (web), or only keep the recording (rrd); every mode writes"
                        " view.rrd into the run folder (`farm view RUN_FOLDER`)")
    r.add_argument("--view-image-hz", type=float, default=5.0,
                   help="with --view: fingertip images per second per finger")
    r.add_argument("--max-restarts", type=int, default=5,
                   help="embedded default: how often each of its services (name server, world, a node)"
                        " is restarted when it dies before the run ends (default 5)")
    r.add_argument("--tls", default=None, metavar="DIR",
                   help="with --farm: mutual TLS as the controller, certificates from `farm certs DIR`")
    r.add_argument("--pin", default=None, metavar="DIR",
                   help="with --farm: each node's URI from its sensor config in DIR (e.g."
                        " configs/sensors/rig); a name-server entry that differs is refused")
    r.add_argument("--record", action="store_true",
                   help="keep every frame each node processed and every hand and arm command in the run"
                        " folder's record/ (for `farm replay`); live rigs only")
    r.add_argument("--out", default="outputs", help="where run folders are written")
    r.set_defaults(func=run_experiment)
