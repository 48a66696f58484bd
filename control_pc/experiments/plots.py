"""Plots of a run, drawn like the paper's figures, from its ``ticks.csv``.

- exp1 (Fig. "Experiment 1 results"): for step and ramp inputs, the grasp force Fz and the hand
  position over time per mass (upper), and the controller error Delta Fy with its settling band or
  ramp limit (lower), the true shear's rate dotted beside it on a simulated rig;
- exp2 (Fig. "Experiment 2 results"): Delta F and the scaled inputs u through the pour, theta_x and
  theta_y, and the normal force;
- exp3 (Fig. "Experiment 3 results"): predicted and true (FT) forces, the velocity command and the
  displacement, per axis.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from control_pc.controllers.config import CAMERA_RATE_HZ  # noqa: E402
from control_pc.experiments.metrics import backward_rate  # noqa: E402
from control_pc.experiments.recording import Ticks, read_ticks  # noqa: E402

COLORS = {100: "tab:blue", 200: "tab:orange", 300: "tab:red"}


def _save(fig, path: Path) -> Path:
    if _FAILED:
        names = sorted(_FAILED)
        fig.text(0.01, 0.005, f"missed the paper's criteria: {', '.join(names[:8])}"
                 + (", ..." if len(names) > 8 else ""), color="tab:red", fontsize=8, va="bottom")
    fig.tight_layout(rect=(0, 0.02, 1, 1) if _FAILED else None)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _first_trials(df, prefix: str) -> dict:
    """The first trial of each mass for an input kind: {mass: rows} (``rows.name``: its trial)."""
    out = {}
    for trial in df.trials():
        if trial.startswith(prefix + "-"):
            mass = int(float(trial.split("-")[1].rstrip("g")))
            if mass not in out:
                out[mass] = df.where(trial=trial)
                out[mass].name = trial
    return out


def plot_exp1(df, out: Path, rate: str = "difference", window_s: Optional[float] = None) -> list[Path]:
    """``rate``, ``window_s``: the controller's shear-rate method and window (seconds); with them and
    the world's truth in the ticks, the true shear's rate is drawn dotted beside the error the
    fingertips read."""
    fig, axes = plt.subplots(3, 2, figsize=(12, 9), sharex="col")
    for col, kind in enumerate(("step", "ramp")):
        trials = _first_trials(df, kind)
        for mass, rows in sorted(trials.items()):
            inputs = rows.where(phase="input")
            if not len(inputs):
                continue
            t = rows["time_s"] - np.nanmin(inputs["time_s"])
            c = COLORS.get(mass, None)
            m = _mark(rows.name)
            axes[0, col].plot(t, rows["fz_sum_n"], color=c, label=f"{mass} g, predicted{m}")
            if np.any(np.isfinite(rows["true_fz_sum_n"])):
                axes[0, col].plot(t, rows["true_fz_sum_n"], color=c, ls=":", lw=1, label=f"{mass} g, true")
            axes[1, col].plot(t, rows["hand_position_ticks"], color=c, label=f"{mass} g")
            shown = rows["hand_position_ticks"][(t > -1.5) & np.isfinite(rows["hand_position_ticks"])]
            if shown.size:
                lo, hi = axes[1, col].get_ylim() if mass != min(trials) else (np.inf, -np.inf)
                axes[1, col].set_ylim(min(lo, shown.min() - 20), max(hi, shown.max() + 20))
            axes[2, col].plot(t, rows["delta_fy_n_per_s"], color=c, label=f"{mass} g{m}",
                              ls="--" if m else "-")
            if window_s and np.any(np.isfinite(rows["true_fy_sum_n"])):
                true_rate = backward_rate(rows["time_s"], rows["true_fy_sum_n"], method=rate,
                                          window_s=window_s)
                axes[2, col].plot(t, true_rate, color=c, ls=":", lw=1, label=f"{mass} g, true shear")
        axes[0, col].axhline(9.0, color="k", ls="--", lw=0.8, label="crush force (full cup)")
        axes[0, col].set_ylabel("grasp force Fz (N)")
        axes[1, col].set_ylabel("hand position u (ticks)")
        if kind == "step":
            axes[2, col].axhspan(-0.05, 0.05, color="tab:green", alpha=0.2, label="settling band +-0.05 N/s")
        else:
            axes[2, col].axhline(0.25, color="tab:red", ls="--", lw=0.8, label="limit 0.25 N/s")
            axes[2, col].axhline(-0.25, color="tab:red", ls="--", lw=0.8)
        axes[2, col].set_ylabel("error dFy (N/s)")
        axes[2, col].set_xlabel("time from the start of the input (s)")
        axes[0, col].set_title(f"{kind} input")
        for a in axes[:, col]:
            a.grid(alpha=0.3)
            a.set_xlim(left=-1.5)
        axes[0, col].legend(fontsize=7, ncol=2)
        axes[2, col].legend(fontsize=7)
    fig.suptitle("Experiment 1: force feedback while rice is poured into the cup")
    return [_save(fig, out / "exp1_results.png")]


def plot_exp2(df, out: Path) -> list[Path]:
    trial = next((t for t in df.trials() if t.startswith("pour-") and "unscaled" not in t), None)
    if trial is None:
        return []
    rows = df.where(trial=trial, phase=("fill", "rotate", "pour", "return", "after"))
    t = rows["time_s"] - np.nanmin(rows["time_s"])
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    axes[0].plot(t, rows["delta_fx_n_per_s"], label="dFx")
    axes[0].plot(t, rows["delta_fy_n_per_s"], label="dFy")
    axes[0].plot(t, rows["u_x"], ls="--", label="u_x = S_x dFx")
    axes[0].plot(t, rows["u_y"], ls="--", label="u_y = S_y dFy")
    axes[0].set_ylabel("shear rate (N/s)")
    axes[1].plot(t, rows["theta_x_deg"], label="theta_x")
    axes[1].plot(t, rows["theta_y_deg"], label="theta_y")
    axes[1].set_ylabel("angle to gravity (deg)")
    axes[2].plot(t, rows["fz_sum_n"], label="Fz predicted")
    if np.any(np.isfinite(rows["true_fz_sum_n"])):
        axes[2].plot(t, rows["true_fz_sum_n"], ls=":", label="Fz true")
        ax2 = axes[2].twinx()
        ax2.plot(t, 1000 * rows["true_rice_kg"], color="tab:brown", lw=1, label="rice in the cup (g)")
        ax2.set_ylabel("rice (g)")
        ax2.legend(loc="upper right", fontsize=8)
    axes[2].set_ylabel("normal force (N)")
    axes[2].set_xlabel("time (s)")
    for phase in ("rotate", "pour", "return"):
        sel = rows.text("phase") == phase
        if sel.any():
            for a in axes:
                a.axvspan(t[sel].min(), t[sel].max(), color="grey", alpha=0.08)
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"Experiment 2: pouring ({trial}{_mark(trial)}); shaded: rotation, pour, return")
    return [_save(fig, out / "exp2_results.png")]


def plot_exp3(df, out: Path) -> list[Path]:
    trial = next((t for t in df.trials() if t.startswith("lead-") and "constant" not in t), None)
    if trial is None:
        return []
    rows = df.where(trial=trial, phase=("lead", "released"))
    t = rows["time_s"] - np.nanmin(rows["time_s"])
    fig, axes = plt.subplots(3, 3, figsize=(14, 8), sharex=True)
    base = {k: np.nanmedian(rows[f"{k}_sum_n"][:10]) for k in ("fx", "fy", "fz")}
    for i, (k, ax_name) in enumerate((("fx", "x"), ("fy", "y"), ("fz", "z"))):
        axes[0, i].plot(t, rows[f"{k}_sum_n"] - base[k], label="predicted (change)")
        axes[0, i].plot(t, rows[f"ft_{ax_name}_n"], ls=":", label="FT ground truth")
        axes[0, i].set_title(f"grasp {ax_name}")
        axes[0, i].set_ylabel("force (N)")
        axes[1, i].plot(t, 1000 * rows[f"v_cmd_{'xyz'[i]}"], color="tab:green")
        axes[1, i].set_ylabel(f"velocity command {'xyz'[i]} (mm/s, base)")
        axes[2, i].plot(t, 1000 * (rows[f"arm_{'xyz'[i]}_m"] - rows[f"arm_{'xyz'[i]}_m"][0]),
                        color="tab:purple")
        axes[2, i].set_ylabel(f"displacement {'xyz'[i]} (mm, base)")
        axes[2, i].set_xlabel("time (s)")
        axes[0, i].legend(fontsize=8)
    for a in axes.ravel():
        a.grid(alpha=0.3)
    fig.suptitle(f"Experiment 3: leader-follower ({trial}{_mark(trial)})")
    return [_save(fig, out / "exp3_results.png")]


def plot_run(exp: str, ticks_csv: Path, out: Path, trials: Optional[set] = None,
             failed: Optional[set] = None) -> list[Path]:
    """The run's figure. ``trials``: draw only these (the finished ones of an interrupted run);
    ``failed``: trials that missed the paper's criteria, marked in the legend and under the figure."""
    df = read_ticks(ticks_csv)
    if trials is not None:
        df = Ticks([r for r in df.rows if r.get("trial") in trials])
    if not len(df):
        return []
    global _FAILED
    _FAILED = set(failed or ())
    try:
        if exp == "exp1":
            return plot_exp1(df, Path(out), *_shear_rate(Path(ticks_csv).parent / "config.json"))
        return {"exp2": plot_exp2, "exp3": plot_exp3}[exp](df, Path(out))
    finally:
        _FAILED = set()


#: the trials plot_run was told missed the criteria (read by _save and the legends)
_FAILED: set = set()


def _mark(trial: str) -> str:
    return " [MISSED]" if trial in _FAILED else ""


def _shear_rate(config_json: Path) -> tuple[str, Optional[float]]:
    """The run's force-feedback rate method and window (seconds) from its resolved config; a run
    whose config gave the window in samples only is read at the camera's 60 Hz."""
    try:
        ff = json.loads(config_json.read_text())["gains"]["force_feedback"]
        window_s = ff.get("window_s")
        if window_s is None:
            window_s = int(ff["window"]) / CAMERA_RATE_HZ
        return str(ff.get("rate", "difference")), float(window_s)
    except (OSError, ValueError, KeyError, TypeError):
        return "difference", None
