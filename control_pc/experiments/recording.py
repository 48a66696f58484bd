"""Every control tick of a run as one CSV row, written and flushed as it happens (a run killed
part-way keeps every tick before it), and kept in memory for the trial's metrics.

Columns: time, trial and phase; the fingers the tick used and those it left out (stale, with
why); per finger the predictions, SSIM and reading age; the controller's
SSIM mean, Delta F, u_x, u_y, theta_x, theta_y, u; the hand's command and position; the arm's pose and
velocity; and, on the simulated rig, the world's ground truth (true summed forces, the FT reading,
mass, rice, crush force, slip, dropped, crushed).
"""

from __future__ import annotations

import csv
import threading
from pathlib import Path
from typing import Optional

import numpy as np

from control_pc.control.loop import TickRecord
from microtac_farm import FINGERS

PRED_KEYS = ("fx_n", "fy_n", "fz_n", "z_mm", "alpha_deg", "beta_deg")
CONTROL_KEYS = ("ssim_mean", "fx_sum_n", "fy_sum_n", "fz_sum_n", "delta_fx_n_per_s", "delta_fy_n_per_s",
                "u_x", "u_y", "theta_x_deg", "theta_y_deg", "u")
TRUTH_KEYS = ("time_s", "fx_sum_n", "fy_sum_n", "fz_sum_n", "mass_kg", "rice_kg", "poured_out_kg",
              "crush_force_n",
              "slid_mm", "gross_slip_mm", "dropped", "crushed", "tilt_deg", "leader_waypoint",
              *(f"{f}_{k}" for f in FINGERS for k in ("fy_n", "fz_n")))  # each fingertip's true forces

COLUMNS = (["time_s", "trial", "phase", "controller", "stale", "fingers_used", "missing"]
           + [f"{f}_{k}" for f in FINGERS for k in (*PRED_KEYS, "ssim", "age_ms", "frame")]
           + list(CONTROL_KEYS)
           + ["hand_command_ticks", "hand_position_ticks", "tick_ms"]
           + [f"arm_{k}" for k in ("x_m", "y_m", "z_m", "rx", "ry", "rz")]
           + [f"arm_v{k}" for k in ("x", "y", "z")]
           + [f"v_cmd_{k}" for k in ("x", "y", "z")]
           + [f"true_{k}" for k in TRUTH_KEYS]
           + ["ft_x_n", "ft_y_n", "ft_z_n"])


#: the phase of the ticks logged while a procedure resets the world for its next trial
BETWEEN_TRIALS = "reset"


class TickLog:
    def __init__(self, path: Path, experimenter=None):
        self.path = Path(path)
        self._fh = open(self.path, "w", newline="", buffering=1)  # noqa: SIM115 - closed in close()
        self._writer = csv.DictWriter(self._fh, fieldnames=COLUMNS, extrasaction="ignore")
        self._writer.writeheader()
        self.experimenter = experimenter
        self.trial = ""
        self.phase = ""
        self.rows: list[dict] = []
        self._lock = threading.Lock()
        self._last_arm_pose = None
        # the run's timing, over every trial: each fingertip's reading age at every tick that had
        # readings, and the ticks the loop held because a reading was too old
        self._ages_ms: list[float] = []
        # simulated seconds per wall-clock second of the rig's clock (ticks' time_s); a reading's
        # age is measured on the wall clock and logged in the rig's time
        self.time_scale = 1.0
        self._ticks = 0
        self._held_ticks = 0
        self._degraded_ticks = 0  # ticks controlled on fewer fingertips than all
        # called with each tick's row after it is written, on the loop's thread (the live view's
        # ``RunView.tick``, which only appends it): keep them to microseconds
        self.listeners: list = []

    def set_context(self, trial: str, phase: str) -> None:
        with self._lock:
            self.trial, self.phase = trial, phase

    def start_trial(self) -> None:
        with self._lock:
            self.rows = []

    def snapshot(self) -> list[dict]:
        """The trial's rows so far, copied under the lock. In real time the loop's thread appends a
        row every tick, so a trial's metrics taken column by column from ``rows`` itself can get
        columns of different lengths."""
        with self._lock:
            return list(self.rows)

    def tail(self, n: int) -> list[dict]:
        """The trial's last ``n`` rows, copied under the lock (a poll of the newest rows that does
        not copy a long trial's every row each time)."""
        with self._lock:
            return self.rows[-int(n):] if n > 0 else []

    def __call__(self, record: TickRecord) -> None:
        row: dict = {"time_s": record.time_s, "stale": record.stale[:200], "tick_ms": record.compute_ms,
                     "missing": "; ".join(f"{f}: {why}" for f, why in record.missing.items())[:300]}
        ages = []
        if record.inputs is not None:
            row["fingers_used"] = "+".join(record.inputs.readings)
            for f, r in record.inputs.readings.items():
                row[f"{f}_ssim"] = r.ssim
                row[f"{f}_frame"] = r.frame_index
                wall_now = record.time_s / self.time_scale
                row[f"{f}_age_ms"] = age = r.age_s(wall_now) * self.time_scale * 1e3
                ages.append(age)
                for k in PRED_KEYS:
                    row[f"{f}_{k}"] = (r.predictions or {}).get(k)
            row["hand_position_ticks"] = record.inputs.hand_position_ticks
            pose = record.inputs.arm_pose
            if pose is not None:
                for k, v in zip(("x_m", "y_m", "z_m", "rx", "ry", "rz"), pose):
                    row[f"arm_{k}"] = float(v)
        if record.command is not None:
            rec = record.command.record
            row["controller"] = rec.get("controller", "")
            for k in CONTROL_KEYS:
                row[k] = rec.get(k)
            row["hand_command_ticks"] = record.command.hand_position_ticks
            v = rec.get("v_base_m_s")
            if v is not None:
                row["v_cmd_x"], row["v_cmd_y"], row["v_cmd_z"] = v
        if self.experimenter is not None and getattr(self.experimenter, "has_truth", False):
            truth = self.experimenter.truth()
            for k in TRUTH_KEYS:
                row[f"true_{k}"] = truth.get(k)
            vel = truth.get("arm_velocity")
            if vel is not None:
                row["arm_vx"], row["arm_vy"], row["arm_vz"] = vel[:3]
            ft = truth.get("ft_n")  # the bar's FT reading, in the same call (one round trip a tick)
            if ft is not None:
                row["ft_x_n"], row["ft_y_n"], row["ft_z_n"] = ft
        with self._lock:
            # the context as it is now, after the world was read: a procedure that set it and then
            # reset the world cannot have its new world's state logged under the old context
            row["trial"], row["phase"] = self.trial, self.phase
            self._writer.writerow(row)
            if self.phase != BETWEEN_TRIALS:  # in the file, in no trial's rows
                self.rows.append(row)
            self._ticks += 1
            self._held_ticks += bool(record.stale)
            self._degraded_ticks += bool(record.missing) and not record.stale
            self._ages_ms.extend(ages)
        for listener in self.listeners:
            listener(row)

    def timing(self) -> dict:
        """The run's readings as the loop saw them: their ages (ms of the rig's time, every
        fingertip at every tick that had readings) at p50, p90 and p99, how many ticks held the
        hand on a stale one, how many ran on fewer fingertips than all, and the rig's time scale."""
        with self._lock:
            ages = np.asarray(self._ages_ms, dtype=float)
            ticks, held, degraded = self._ticks, self._held_ticks, self._degraded_ticks
        ages = ages[np.isfinite(ages)]
        out = {"ticks": ticks, "held_ticks": held, "degraded_ticks": degraded, "time_scale": self.time_scale}
        for q in (50, 90, 99):
            out[f"age_p{q}_ms"] = float(np.percentile(ages, q)) if ages.size else None
        return out

    def close(self) -> None:
        self._fh.close()


def column(rows: list[dict], key: str, phase: Optional[str] = None) -> list:
    return [r.get(key) for r in rows if phase is None or r.get("phase") == phase]


class Ticks:
    """A read ``ticks.csv``: ``t["fz_sum_n"]`` is a float array (NaN where empty), ``t.text("phase")``
    a string array, ``t.where(trial=..., phase=(...))`` the matching rows."""

    def __init__(self, rows: list[dict]):
        self.rows = rows

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, key: str):
        import numpy as np

        out = np.full(len(self.rows), np.nan)
        for i, r in enumerate(self.rows):
            v = r.get(key)
            if v not in (None, ""):
                try:
                    out[i] = float(v)
                except ValueError:
                    out[i] = float(v == "True")
        return out

    def text(self, key: str):
        import numpy as np

        return np.array([str(r.get(key, "")) for r in self.rows])

    def trials(self) -> list[str]:
        seen: dict = {}
        for r in self.rows:
            seen.setdefault(str(r.get("trial", "")), None)
        return [t for t in seen if t]

    def where(self, **match) -> Ticks:
        def ok(r):
            for k, v in match.items():
                if isinstance(v, (tuple, list)):
                    if r.get(k) not in v:
                        return False
                elif r.get(k) != v:
                    return False
            return True

        return Ticks([r for r in self.rows if ok(r)])


def read_ticks(path: Path) -> Ticks:
    with open(path, newline="") as fh:
        return Ticks(list(csv.DictReader(fh)))
