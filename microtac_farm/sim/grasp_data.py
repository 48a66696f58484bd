"""Tactile frames from the grasps themselves, labelled by the world: training data for the grasp's range.

The tap-and-shear datasets (``farm datasets``) sample poses over the paper's whole range: depths to
4 mm, shears to 2 mm, so normal forces to 12 N per fingertip. A cup held by the gentle grasp and
force feedback sits in the lightest fifth of that (0.1-2 N a fingertip), where the models' shear
error depends on the grip; the controller differentiates that error. As on the rig, where one
would collect more data over the working range, this runs experiment-1 grasps in lock-step on the
true forces (the oracle) and saves each fingertip's frame with its contact's pose and forces, in
the lab layout (``processed_images/image_N.png``, ``targets.csv``, ``collect_params.json``) that
``farm train`` and ``microtac_farm.learning.finetune`` read. Seeds are apart from the experiments'.

``--control models`` closes the loop on the shipped models' predictions instead (the labels are
still the world's): the grasps then visit the states the models' own control drives them into,
such as the hand closing fast on a light grip while the pour starts, where a model whose shear
error follows the normal force feeds that error back into the grip.

``--slice N --states DIR`` renders N frames a fingertip densely over the states the grasps in DIR
visited instead of running grasps: each fingertip's depth and y-shear drawn uniformly and
independently over the box its grasp frames span (with a margin), at its mount's fixed tilt, with no
x-shear, labelled by the twin's contact law. In a held grasp the shear follows the grip, so the
grasp frames teach a model part of that correlation; the slice keeps their range and not it.

    python -m microtac_farm.sim.grasp_data --out datasets_grasp --trials 12 [--control models]
    python -m microtac_farm.sim.grasp_data --out datasets_slice --slice 3000 --states datasets_grasp
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from control_pc.control.lockstep import LockstepFingertips, LockstepRig, sensor_configs
from control_pc.control.loop import LoopConfig
from control_pc.controllers import load_gains
from control_pc.experiments import procedures as proc
from control_pc.experiments.config import load_experiment_config
from control_pc.experiments.recording import TickLog
from control_pc.experiments.rig import Idle, LockstepExperimentRig
from microtac_farm import FINGERS, resources
from microtac_farm.sim.collection.interfaces import ArmPose, FrameStamp
from microtac_farm.sim.collection.protocol import Sample
from microtac_farm.sim.collection.writer import CollectionWriter
from microtac_farm.sim.twin import ContactPose, TwinSensor, make_sensor_params, solve_contact
from microtac_farm.sim.world.api import WorldAPI
from microtac_farm.sim.world.experimenter import WorldExperimenter
from microtac_farm.sim.world.params import load_world_params
from microtac_farm.sim.world.world import World


class _Saver(TickLog):
    """The tick log, also saving every ``every``-th tick's frames while the cup is held, through the
    collection writer (the lab layout, the node's 240x135 processing, the true forces as labels)."""

    def __init__(self, path: Path, out: Path, api: WorldAPI, tips: LockstepFingertips, every: int,
                 params: dict):
        super().__init__(path)
        self.api, self.tips, self.every = api, tips, every
        self.writers = {f: CollectionWriter(out / f, {**params, "sensor": f}) for f in FINGERS}
        self._tick = 0

    @property
    def count(self) -> dict:
        return {f: w.next_index - 1 for f, w in self.writers.items()}

    def __call__(self, record) -> None:
        super().__call__(record)
        self._tick += 1
        world = self.api.world
        if self._tick % self.every or world.supported or world.dropped or self.phase in ("", "pregrasp"):
            return
        for f, writer in self.writers.items():
            contact = world.contact(f)
            if contact.fz_n <= 0:
                continue
            p = contact.pose
            forces = np.array([contact.fx_n, contact.fy_n, contact.fz_n])
            writer.append(Sample(writer.next_index, ArmPose(p.z_mm, p.alpha_deg, p.beta_deg, p.x_mm, p.y_mm),
                                 forces, self.tips.tips[f].twin.render_contact(contact, add_noise=True),
                                 FrameStamp(self._tick, world.time_s), world.time_s, forces))

    def close(self) -> None:
        super().close()
        for w in self.writers.values():
            w.close()


def collect(out: Path, trials: int, seed: int = 50_000, every: int = 4, control: str = "oracle") -> dict:
    """``control``: "oracle" (the loop acts on the true forces) or "models" (on the shipped models)."""
    if control not in ("oracle", "models"):
        raise ValueError(f"control must be 'oracle' or 'models', got {control!r}")
    out.mkdir(parents=True, exist_ok=True)
    gains = load_gains()
    cfg = load_experiment_config("exp1", None, {"after_s": 2.0})
    api = WorldAPI(World(load_world_params()))
    live = sensor_configs(resources.data_path("configs", "sensors", "live"))
    configs = None
    if control == "models":
        from control_pc.experiments.runner import with_shipped_models

        configs = with_shipped_models(live, "torch")
    tips = LockstepFingertips(api, configs=configs, oracle=control == "oracle",
                              processing=live["index"].processing)
    params = {"source": "grasp frames (microtac_farm.sim.grasp_data)", "trials": trials,
              "seed": seed, "every_ticks": every, "control": control}
    saver = _Saver(out / "ticks.csv", out, api, tips, every, params)
    experimenter = WorldExperimenter(api)
    saver.experimenter = experimenter
    rig = LockstepExperimentRig(LockstepRig(api, tips, Idle(), LoopConfig(), on_tick=saver), experimenter)
    rng = np.random.default_rng(seed)
    try:
        for i in tqdm(range(trials), desc="grasp frames", unit="trial"):
            kind = "step" if i % 2 == 0 else "ramp"
            mass = float(rng.uniform(50, 300))
            c = dataclasses.replace(cfg, seed=seed + 97 * i, step_duration_s=float(rng.uniform(0.4, 1.2)),
                                    ramp_duration_s=float(rng.uniform(4.0, 10.0)))
            proc.exp1_trial(rig, saver, c, gains, mass, kind, i)
    finally:
        rig.close()
        saver.close()
    return dict(saver.count)


def state_box(states: Path, finger: str, margin: float = 0.1) -> dict:
    """The box of depth and y-shear (mm) that ``finger``'s grasp frames in ``states`` span, widened by
    ``margin`` of its size on each side (the depth kept above 0)."""
    path = Path(states) / finger / "targets.csv"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no grasp frames for {finger} (make them with grasp_data --out)")
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")
    if data.size == 0:
        raise ValueError(f"{path}: no grasp frames for {finger}")
    box = {}
    for key, col in (("z_mm", "pose_z"), ("y_mm", "shear_y")):
        v = np.atleast_1d(data[col]).astype(float)
        lo, hi = float(v.min()), float(v.max())
        pad = margin * (hi - lo)
        low = lo - pad
        if key == "z_mm" and low <= 0:
            low = lo / 2  # every frame in contact
        box[key] = (low, hi + pad)
    return box


def collect_slice(out: Path, n: int, states: Path, seed: int = 70_000) -> dict:
    """Render ``n`` frames a fingertip over the box of its grasp states (``state_box``): depth and
    y-shear uniform and independent, the mount's tilt, no x-shear; the labels are the twin's contact
    law (the same law and parameters the world solves), the frame the fingertip's twin with noise."""
    if n < 1:
        raise ValueError(f"--slice needs at least one frame a fingertip, got {n}")
    out.mkdir(parents=True, exist_ok=True)
    world = World(load_world_params())
    boxes = {f: state_box(states, f) for f in FINGERS}
    counts = {}
    with tqdm(total=n * len(FINGERS), desc="slice frames", unit="frame") as bar:
        for k, f in enumerate(FINGERS):
            box = boxes[f]
            alpha, beta = (float(a) for a in world.params.surface_tilt_deg[f])  # the mount's tilt
            params = {"source": "grasp-state slice (microtac_farm.sim.grasp_data --slice)",
                      "states": str(states), "box": {**box, "alpha_deg": alpha, "beta_deg": beta},
                      "n": n, "seed": seed, "sensor": f}
            writer = CollectionWriter(out / f, params)
            twin = TwinSensor(make_sensor_params(f, 0))
            rng = np.random.default_rng(seed + k)
            try:
                while writer.next_index <= n:
                    pose = ContactPose(z_mm=float(rng.uniform(*box["z_mm"])), alpha_deg=alpha, beta_deg=beta,
                                       x_mm=0.0, y_mm=float(rng.uniform(*box["y_mm"])))
                    contact = solve_contact(pose, world.contact_params)
                    forces = np.array([contact.fx_n, contact.fy_n, contact.fz_n])
                    i = writer.next_index
                    writer.append(Sample(i, ArmPose(pose.z_mm, pose.alpha_deg, pose.beta_deg, pose.x_mm,
                                                    pose.y_mm), forces,
                                         twin.render_contact(contact, add_noise=True),
                                         FrameStamp(i, 0.0), 0.0, forces, contact.slipping))
                    bar.update()
            finally:
                writer.close()
            counts[f] = writer.next_index - 1
    return counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--seed", type=int, default=None, help="default 50000 (grasps), 70000 (--slice)")
    ap.add_argument("--every", type=int, default=4, help="save every n-th control tick")
    ap.add_argument("--control", choices=("oracle", "models"), default="oracle",
                    help="what the loop acts on: the true forces or the shipped models' predictions")
    ap.add_argument("--slice", type=int, default=None, metavar="N",
                    help="instead of grasps, render N frames a fingertip over the grasp states of --states")
    ap.add_argument("--states", type=Path, default=None,
                    help="with --slice: grasp frames (a grasp_data --out folder) whose states to span")
    args = ap.parse_args(argv)
    if args.slice is not None:
        if args.states is None:
            ap.error("--slice needs --states (a folder of grasp frames)")
        counts = collect_slice(args.out, args.slice, args.states, 70_000 if args.seed is None else args.seed)
    else:
        counts = collect(args.out, args.trials, 50_000 if args.seed is None else args.seed, args.every,
                         args.control)
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
