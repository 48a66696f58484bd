"""What each experiment varies (the paper's procedures), from ``configs/experiments/<exp>.yaml``
and the command line.

Example::

    cfg = load_experiment_config("exp1", overrides={"masses_g": [300], "trials": 1})
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

from microtac_farm import resources
from microtac_farm.common.config import build, read_yaml_mapping
from microtac_farm.common.errors import ConfigError


def default_experiment_path(exp: str) -> Path:
    """``configs/experiments/<exp>.yaml`` of the data root (``microtac_farm.resources``)."""
    return resources.data_path("configs", "experiments", f"{exp}.yaml")


@dataclass(frozen=True)
class GraspPhases:
    """The common start of every trial: pre-grasp pose, gentle grasp, the stand taken away."""

    pregrasp_ticks: float = 7050.0  # just short of the object
    pregrasp_s: float = 0.8
    gentle_timeout_s: float = 15.0
    settle_s: float = 1.2  # force feedback on before the disturbance (fills its 50-sample window)


@dataclass(frozen=True)
class Exp1Config:
    """Experiment 1: gentle grasp, then force feedback while rice is added (step and ramp)."""

    masses_g: list = field(default_factory=lambda: [100, 200, 300])
    inputs: list = field(default_factory=lambda: ["step", "ramp"])
    trials: int = 5
    step_duration_s: float = 0.8  # "added as quickly as possible" (300 g poured from a beaker)
    ramp_duration_s: float = 8.0  # "over a period of 7-9 seconds"
    duration_spread: float = 0.1  # each trial's pour lasts duration x (1 +- spread), uniform, by its seed
    after_s: float = 3.0  # recorded after the input ends
    seed: int = 0
    baselines: bool = True
    grasp: GraspPhases = field(default_factory=GraspPhases)

    def __post_init__(self) -> None:
        bad = [i for i in self.inputs if i not in ("step", "ramp")]
        if bad:
            raise ValueError(f"inputs {bad}: each must be 'step' or 'ramp'")
        if self.trials < 1 or not self.masses_g or any(m <= 0 for m in self.masses_g):
            raise ValueError("trials must be >= 1 and masses_g positive")


@dataclass(frozen=True)
class Exp2Config:
    """Experiment 2: fill, rotate gamma about the grasp frame and back while rice pours out."""

    mass_g: float = 200.0
    fill_duration_s: float = 0.8  # "poured into the cup like in experiment 1": its step
    fill_spread: float = 0.1  # each trial's fill lasts fill_duration_s x (1 +- spread), by its seed
    gamma_deg: float = 120.0
    rotation_speed_deg_s: float = 30.0
    hold_s: float = 3.0  # at the end of the rotation, while it pours
    after_s: float = 2.0
    trials: int = 20
    seed: int = 100
    baselines: bool = True
    baseline_trials: int = 5
    grasp: GraspPhases = field(default_factory=GraspPhases)


@dataclass(frozen=True)
class Exp3Config:
    """Experiment 3: the leader guides the bar origin -> x -> origin -> y -> origin -> z -> origin."""

    path_mm: list = field(default_factory=lambda: [[0, 0, 0], [100, 0, 0], [0, 0, 0], [0, 100, 0],
                                                   [0, 0, 0], [0, 0, 100], [0, 0, 0]])
    grasp_force_n: float = 6.0  # the bar is gripped firmly (a constant grasp)
    # before the follower takes its baseline, the grip must have settled: the summed normal force
    # changing by under settle_rate_n_per_s over the last settle_window_s (the hand's servo keeps
    # winning back the droop of a new grip for seconds, and a baseline taken while it does leaves a
    # resting offset that the law reads as a push)
    settle_rate_n_per_s: float = 0.05
    settle_window_s: float = 1.0
    settle_timeout_s: float = 8.0
    timeout_s: float = 90.0
    # the leader's release, sensed: after the leader has pushed (some grasp-frame force at or above
    # release_threshold_n for release_engage_s), every force under it for release_quiet_s. The
    # threshold is the follower's 0.2 N dead-band (no motion below it); the quiet time outlasts the
    # leader's rests at the waypoints (1.5 s in the simulated world)
    release_threshold_n: float = 0.2
    release_quiet_s: float = 3.0
    release_engage_s: float = 0.2
    after_release_s: float = 3.0
    trials: int = 1
    seed: int = 200
    baselines: bool = True
    grasp: GraspPhases = field(default_factory=GraspPhases)

    def __post_init__(self) -> None:
        for name in ("release_threshold_n", "release_quiet_s", "release_engage_s", "timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


EXPERIMENTS = {"exp1": Exp1Config, "exp2": Exp2Config, "exp3": Exp3Config}


def load_experiment_config(exp: str, path: Optional[Union[str, os.PathLike]] = None,
                           overrides: Optional[dict] = None, sources: Optional[dict] = None):
    """``overrides`` (the command line's values) go over the file's. An error names its real
    source: the file for what the file says, and for an override the flag ``sources[key]`` that set
    it (or the key, where none is given)."""
    if exp not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {exp!r}; choose one of {sorted(EXPERIMENTS)}")
    path = Path(path) if path else default_experiment_path(exp)
    raw = read_yaml_mapping(path, "experiment config", empty_ok=True)
    raw.pop("description", None)
    cls = EXPERIMENTS[exp]
    base = build(cls, raw, str(path))
    given = {k: v for k, v in (overrides or {}).items() if v is not None}
    for key, value in given.items():
        flag = (sources or {}).get(key, f"override {key}")
        try:
            build(cls, {**raw, key: value}, flag)
        except ConfigError as exc:
            text = str(exc)
            if text.startswith(flag + ": "):
                text = text[len(flag) + 2:]
            raise ConfigError(f"{flag} {_shown(value)}: {text}") from exc
    return build(cls, {**raw, **given}, f"{path} with the command line's values") if given else base


def _shown(value) -> str:
    if isinstance(value, (list, tuple)):
        return " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)
