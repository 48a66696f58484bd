"""Tactile frames from the grasps themselves, labelled by the world: training data for the grasp's range.

The tap-and-shear datasets (``farm datasets``) sample poses over the paper's whole range: depths to
4 mm, shears to 2 mm, so normal forces to 12 N per fingertip. A cup held by the gentle grasp and
force feedback sits in the lightest fifth of that (0.1-2 N a fingertip), where the models' shear
error depends on the grip; the controller differentiates that error. As on the rig, where one
would collect more data over the working range, this runs experiment-1 grasps in lock-step on the
true forces (the oracle) and saves each fingertip's frame with its contact's pose and forces, in
the lab layout (``processed_images/image_N.png``, ``targets.csv``, ``collect_params.json``) that
``farm train`` and ``microtac_farm.learning.finetune`` read. Seeds are apart from the experiments'.

    python -m control_pc.experiments.grasp_data --out datasets_grasp --trials 12
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from control_pc.control.lockstep import REPO, LockstepFingertips, LockstepRig, sensor_configs
from control_pc.control.loop import LoopConfig
from control_pc.controllers import load_gains
from control_pc.experiments import procedures as proc
from control_pc.experiments.config import load_experiment_config
from control_pc.experiments.recording import TickLog
from control_pc.experiments.rig import Idle, LockstepExperimentRig, WorldExperimenter
from control_pc.world.api import WorldAPI
from control_pc.world.params import load_world_params
from control_pc.world.world import World
from microtac_farm import FINGERS
from microtac_farm.config import ProcessingConfig
from microtac_farm.processing import process_frame

COLUMNS = ("sensor_image", "pose_z", "pose_Rx", "pose_Ry", "fx_n", "fy_n", "fz_n")
STORE = ProcessingConfig(size=(240, 135), gray=True)  # as the tap-and-shear datasets store frames


class _Saver(TickLog):
    """The tick log, also saving every ``every``-th tick's frames while the cup is held."""

    def __init__(self, path: Path, out: Path, api: WorldAPI, tips: LockstepFingertips, every: int):
        super().__init__(path)
        self.out, self.api, self.tips, self.every = out, api, tips, every
        self.count = {f: 0 for f in FINGERS}
        self.writers = {}
        for f in FINGERS:
            (out / f / "processed_images").mkdir(parents=True, exist_ok=True)
            fh = open(out / f / "targets.csv", "w", newline="")
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            self.writers[f] = (fh, w)
        self._tick = 0

    def __call__(self, record) -> None:
        super().__call__(record)
        self._tick += 1
        world = self.api.world
        if self._tick % self.every or world.supported or world.dropped or self.phase in ("", "pregrasp"):
            return
        for f in FINGERS:
            contact = world.contact(f)
            if contact.fz_n <= 0:
                continue
            frame = self.tips.tips[f].twin.render_contact(contact, add_noise=True)
            self.count[f] += 1
            name = f"image_{self.count[f]}.png"
            cv2.imwrite(str(self.out / f / "processed_images" / name), process_frame(frame, STORE))
            fh, w = self.writers[f]
            w.writerow([name, contact.pose.z_mm, contact.pose.alpha_deg, contact.pose.beta_deg,
                        contact.fx_n, contact.fy_n, contact.fz_n])

    def close(self) -> None:
        super().close()
        for fh, _ in self.writers.values():
            fh.close()


def collect(out: Path, trials: int, seed: int = 50_000, every: int = 4) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    gains = load_gains()
    cfg = load_experiment_config("exp1", None, {"after_s": 2.0})
    api = WorldAPI(World(load_world_params()))
    live = sensor_configs(REPO / "configs" / "sensors" / "live")
    tips = LockstepFingertips(api, oracle=True, processing=live["index"].processing)
    saver = _Saver(out / "ticks.csv", out, api, tips, every)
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
    for f in FINGERS:
        (out / f / "collect_params.json").write_text(json.dumps(
            {"sensor": f, "source": "grasp frames (control_pc.experiments.grasp_data)", "trials": trials,
             "seed": seed, "every_ticks": every, "n": saver.count[f],
             "processing": {"size": list(STORE.size), "gray": True}}, indent=2))
    return dict(saver.count)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--seed", type=int, default=50_000)
    ap.add_argument("--every", type=int, default=4, help="save every n-th control tick")
    args = ap.parse_args(argv)
    counts = collect(args.out, args.trials, args.seed, args.every)
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
