"""How much each fingertip model's force reading scatters from frame to frame on a still contact.

The twin renders one contact again and again with fresh camera noise (2 grey levels at 1280x720,
about 0.2 after the area resize to the model's 160x90 and its rounding); the model's predictions of
those frames differ by its noise alone. That scatter, summed over the five fingertips and
differenced over the controller's shear-rate window, is the noise floor of Delta Fy
(docs/experiments.md, "The camera's noise sets the window"). It also gives each model's gain on a
light grasp's shear (predicted against true Fy on noise-free frames): a model that reads 0.6 of the
shear needs gains 1/0.6 as high, which scale its noise with them.

Run::

    .venv/bin/python benchmarks/bench_model_noise.py [--weights weights [other_weights ...]]
        [--frames 60] [--window 10]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

from microtac_farm import FINGERS
from microtac_farm.node.model.predictor import TorchPredictor
from microtac_farm.node.model.weights import load_weights
from microtac_farm.node.processing import process_frame
from microtac_farm.sim.twin import ContactPose, TwinSensor, make_sensor_params

REPO = Path(__file__).resolve().parents[1]
# contacts in the grasp's working range: light and firm, with and without a little y-shear
POSES = (ContactPose(z_mm=0.4, y_mm=0.1), ContactPose(z_mm=0.7, y_mm=0.3), ContactPose(z_mm=1.0, y_mm=0.1))


def scatter_mn(weights: Path, finger: str, frames: int) -> dict:
    meta, _ = load_weights(weights)
    params = meta.processing()
    predictor = TorchPredictor(weights)
    keys = list(predictor.output_keys)
    twin = TwinSensor(make_sensor_params(finger))
    sd = {"fy_n": [], "fz_n": []}
    for pose in POSES:
        images = np.stack([process_frame(twin.observe(pose)[0], params) for _ in range(frames)])
        out = predictor.predict_batch(images)
        for k in sd:
            sd[k].append(1000.0 * float(out[:, keys.index(k)].std(ddof=1)))
    result = {f"{k.split('_')[0]}_sd_mn": v for k, v in sd.items()}
    # the gain: predicted against true Fy over a light grasp's y-shear, on noise-free frames
    sweep = [twin.observe(ContactPose(z_mm=0.7, y_mm=y), add_noise=False) for y in np.linspace(0.0, 0.4, 21)]
    true_fy = np.array([c.fy_n for _, c in sweep])
    images = np.stack([process_frame(im, params) for im, _ in sweep])
    pred_fy = predictor.predict_batch(images)[:, keys.index("fy_n")]
    slope, offset = np.polyfit(true_fy, pred_fy, 1)
    result["fy_gain"] = float(slope)
    result["fy_sweep_residual_mn"] = float(1000.0 * np.std(pred_fy - (slope * true_fy + offset), ddof=2))
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, nargs="+", default=[REPO / "weights"],
                    help="folders holding <finger>/model.pt")
    ap.add_argument("--frames", type=int, default=60, help="frames of each contact")
    ap.add_argument("--window", type=int, default=10, help="shear-rate window (samples at 60 Hz)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    for folder in args.weights:
        rows = {f: scatter_mn(folder / f / "model.pt", f, args.frames) for f in FINGERS}
        for f, r in rows.items():
            print(f"{folder}  {f:>6}: Fy sd " + " / ".join(f"{v:.2f}" for v in r["fy_sd_mn"])
                  + " mN, Fz sd " + " / ".join(f"{v:.2f}" for v in r["fz_sd_mn"])
                  + f" mN; Fy gain {r['fy_gain']:.2f}, off the line by {r['fy_sweep_residual_mn']:.1f} mN",
                  flush=True)
        mean_var = np.mean([np.mean(np.square(r["fy_sd_mn"])) for r in rows.values()])
        # sum of five independent fingertips, differenced over `window` samples at 60 Hz
        rate_sd = math.sqrt(5 * 2 * mean_var) / 1000.0 / (args.window / 60.0)
        gain = float(np.mean([r["fy_gain"] for r in rows.values()]))
        summary = {"weights": str(folder), "fy_sd_mn_rms": math.sqrt(mean_var), "fy_gain_mean": gain,
                   # the noise as the controller feels it: in true newtons of shear
                   "fy_sd_mn_rms_over_gain": math.sqrt(mean_var) / gain,
                   f"delta_fy_rate_sd_n_per_s_window_{args.window}": rate_sd, "per_finger": rows}
        print(json.dumps(summary, default=float))


if __name__ == "__main__":
    main()
