"""A run's summary: per-condition statistics of the trials' metrics, the baselines, and the
paper's numbers beside ours; as JSON and as a Markdown table."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Optional

import numpy as np

from control_pc.experiments.metrics import PAPER, summarise


def _count(results, key) -> int:
    return sum(1 for r in results if r.get(key) is True)


def _unknown(results, key) -> int:
    """Trials where ``key`` (dropped, crushed) is not known: no one said."""
    return sum(1 for r in results if r.get(key) is None)


def _unknown_text(n: int) -> str:
    return f" ({n} not known)" if n else ""


def _stat(results, key):
    return summarise([r.get(key) for r in results if isinstance(r.get(key), (int, float))])


#: readings older than this many frames at p50 are more latency than the shipped gains are tuned
#: for (a frame; docs/experiments.md, "Latency"), as is a loop that held on stale ones this often
LATE_P50_FRAMES = 1.5
HELD_FRACTION = 0.01


def timing_warning(loop_stats: dict, readings: Optional[dict], deaths: Sequence[str] = ()) -> Optional[str]:
    """A sentence for the summary when a real-time run did not keep the timing the gains are tuned
    for (the lock-step rig's latency is what ``--latency-ms`` asked for, and it has no loop timer).

    ``deaths``: the services that died (``LocalFarm.events``): they are then named as the cause
    of the ticks held or run on fewer fingertips, with the readings' age beside them."""
    frame_ms = (loop_stats or {}).get("period_target_ms")
    if not readings or not frame_ms or not loop_stats.get("ticks") or readings.get("age_p50_ms") is None:
        return None
    frame_ms *= readings.get("time_scale", 1.0)  # the loop's period is on the wall clock
    p50, p99 = readings["age_p50_ms"], readings["age_p99_ms"]
    held, ticks = readings.get("held_ticks", 0), max(readings.get("ticks", 0), 1)
    late = p50 > LATE_P50_FRAMES * frame_ms
    if not late and held <= HELD_FRACTION * ticks:
        return None
    if deaths:
        degraded = readings.get("degraded_ticks", 0)
        text = ("; ".join(deaths) + f": the loop ran on fewer fingertips than five in {degraded} of"
                f" {ticks} ticks and held the hand on stale readings in {held}.")
        if late:
            return text + (f" The readings were also {p50:.0f} ms old at p50 and {p99:.0f} ms at p99"
                           f" ({p50 / frame_ms:.1f} and {p99 / frame_ms:.1f} frames), more than the"
                           " one frame the shipped gains are tuned for.")
        return text + f" The readings were {p50:.0f} ms old at p50 ({p50 / frame_ms:.1f} frames)."
    return (f"Timing not kept: the readings were {p50:.0f} ms old at p50 and {p99:.0f} ms at p99"
            f" ({p50 / frame_ms:.1f} and {p99 / frame_ms:.1f} frames), and the loop held the hand on"
            f" stale readings in {held} of {ticks} ticks. The shipped gains are tuned for a reading"
            " one frame old (docs/experiments.md, \"Latency\"), so these trials measure this"
            " machine's load as much as the controller: here the five simulated cameras, the world"
            " and the loop share the cores, where the rig gives each camera its own Jetson."
            " `--speed 0.5` (or less) slows the world, the cameras and the loop together;"
            " `--rig lockstep` runs the same code on the simulated clock.")


#: each exp1 trial's line in the summary: the criteria and the steady-state error against the paper's
PER_TRIAL_KEYS = ("trial", "passed", "settling_time_s", "max_error_to_end_n_per_s", "steady_state_error_n_per_s",
                  "steady_state_error_within_paper", "max_grasp_force_true_n", "crush_force_n")


def summarise_run(exp: str, cfg, results: list[dict], wall_s: float, loop_stats: dict,
                  readings: Optional[dict] = None, services: Sequence[str] = (),
                  abandoned: Sequence[dict] = (), ended: Optional[str] = None) -> dict:
    """``services``: each supervised service's death (a sentence); ``abandoned``: the trials a
    death stopped (``{"trial", "abandoned"}``); ``ended``: why the run stopped before its plan's
    end. Either of the last two makes the run fail."""
    main = [r for r in results if not r["trial"].startswith("baseline") and r.get("gravity_scaling", True)
            and r.get("gain_law", "force_modulated") == "force_modulated"]
    baselines = [r for r in results if r not in main]
    out = {"experiment": exp, "wall_s": wall_s, "trials": len(main), "paper": PAPER[exp],
           "control_loop": loop_stats, "readings": readings,
           "timing_warning": timing_warning(loop_stats, readings, services),
           "services": list(services), "abandoned": list(abandoned), "ended": ended,
           "passed_trials": sum(1 for r in main if r.get("passed") is True),
           "failed_trials": sum(1 for r in main if r.get("passed") is False),
           # an outcome not known (the real rig, no answer at the console) is never a pass
           "not_judged_trials": sum(1 for r in main if r.get("passed") is None),
           "baselines": baselines,
           "trial_results": [{"trial": r["trial"], "passed": r.get("passed")} for r in main]}
    out["passed"] = (bool(main) and out["passed_trials"] == len(main) and not abandoned and not ended)
    if exp == "exp1":
        groups = {}
        for r in main:
            groups.setdefault((r["input"], r["mass_g"]), []).append(r)
        out["conditions"] = [{
            "input": kind, "mass_g": mass, "trials": len(rs), "passed": sum(1 for r in rs if r["passed"] is True),
            "not_judged": sum(1 for r in rs if r["passed"] is None),
            "settling_time_s": _stat(rs, "settling_time_s"),
            "steady_state_error_n_per_s": _stat(rs, "steady_state_error_n_per_s"),
            "max_error_during_input_n_per_s": _stat(rs, "max_error_during_input_n_per_s"),
            "max_error_to_end_n_per_s": _stat(rs, "max_error_to_end_n_per_s"),
            "steady_state_error_within_paper": sum(1 for r in rs if r.get("steady_state_error_within_paper")),
            "settling_time_true_s": _stat(rs, "settling_time_true_s"),
            "max_error_during_input_true_n_per_s": _stat(rs, "max_error_during_input_true_n_per_s"),
            "shear_read_over_true": _stat(rs, "shear_read_over_true"),
            "max_grasp_force_true_n": _stat(rs, "max_grasp_force_true_n"),
            "max_grasp_force_pred_n": _stat(rs, "max_grasp_force_pred_n"),
            "crush_force_n": _stat(rs, "crush_force_n"), "hand_rise_ticks": _stat(rs, "hand_rise_ticks"),
            "dropped": _count(rs, "dropped"), "crushed": _count(rs, "crushed"),
            "dropped_unknown": _unknown(rs, "dropped"), "crushed_unknown": _unknown(rs, "crushed"),
        } for (kind, mass), rs in sorted(groups.items())]
        out["per_trial"] = [{k: r.get(k) for k in PER_TRIAL_KEYS} for r in main]
    elif exp == "exp2":
        out["dropped"], out["crushed"] = _count(main, "dropped"), _count(main, "crushed")
        out["dropped_unknown"], out["crushed_unknown"] = _unknown(main, "dropped"), _unknown(main, "crushed")
        out["fz_before_rotation_n"] = _stat(main, "fz_before_rotation_n")
        out["fz_max_during_rotation_n"] = _stat(main, "fz_max_during_rotation_n")
        out["poured_out_g"] = _stat(main, "poured_out_g")
    else:
        out["runs"] = main
    return out


def _fmt(stat: dict, digits: int = 2) -> str:
    """mean (min-max) over several trials; one trial's value and "(1 trial)"; "-" for none."""
    if not stat or stat.get("n", 0) == 0:
        return "-"
    if stat["n"] == 1:
        return f"{stat['mean']:.{digits}f} (1 trial)"
    return f"{stat['mean']:.{digits}f} ({stat['min']:.{digits}f}-{stat['max']:.{digits}f}, {stat['n']} trials)"


def _num(v, digits: int = 2, unit: str = "") -> str:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v):
        return "-" if v is None or isinstance(v, (int, float)) else str(v)
    return f"{v:.{digits}f}{unit}"


def _missed_lines(s: dict) -> list:
    """The trials that missed the criteria (and those not judged), named, for the table's foot."""
    runs = s.get("trial_results") or []
    missed = [r["trial"] for r in runs if r.get("passed") is False]
    unjudged = [r["trial"] for r in runs if not isinstance(r.get("passed"), bool)]
    out = []
    if missed:
        out.append(f"**Missed the paper's criteria ({len(missed)}):** " + ", ".join(missed))
    if unjudged:
        out.append(f"**Not judged ({len(unjudged)}):** " + ", ".join(unjudged))
    return ["", *out] if out else []


def to_markdown(s: dict) -> str:
    exp = s["experiment"]
    not_judged = s.get("not_judged_trials", 0)
    lines = [f"# {exp}: {s['passed_trials']}/{s['trials']} trials passed"
             + (f", {not_judged} not judged" if not_judged else ""), ""]
    if not_judged:
        lines += [f"**{not_judged} trial(s) not judged: what became of the object is not known (no answer"
                  " at the console), so they count as neither passed nor failed, and the run does not"
                  " pass.**", ""]
    loop = s.get("control_loop") or {}
    scale = (s.get("readings") or {}).get("time_scale", 1.0)
    if scale != 1.0:
        lines += [f"Clock: the world, the cameras and the loop ran at {scale:g}x real time (`--speed`);"
                  " the loop's period below is on the wall clock, the readings' ages in the"
                  " experiment's time.", ""]
    if loop.get("period_p50_ms") is not None:
        lines += [f"Control loop: period p50 {loop['period_p50_ms']:.2f} ms, p99 {loop['period_p99_ms']:.2f} ms;"
                  f" jitter p50 {loop['jitter_p50_ms']:.2f} ms, p99 {loop['jitter_p99_ms']:.2f} ms;"
                  f" {loop['overruns']} overruns in {loop['ticks']} ticks.", ""]
    readings = s.get("readings") or {}
    if readings.get("age_p50_ms") is not None:
        lines += [f"Readings: {readings['age_p50_ms']:.1f} ms old at p50, {readings['age_p90_ms']:.1f} ms"
                  f" at p90, {readings['age_p99_ms']:.1f} ms at p99; the hand held on stale readings in"
                  f" {readings['held_ticks']} of {readings['ticks']} ticks.", ""]
    if readings.get("degraded_ticks"):
        lines += [f"The loop ran on fewer fingertips than five (the others' readings stale, the grasp"
                  f" frame scaled to five) in {readings['degraded_ticks']} of {readings['ticks']} ticks.", ""]
    if s.get("services"):
        lines += ["Services that died: " + "; ".join(s["services"]) + ".", ""]
    for a in s.get("abandoned") or []:
        lines += [f"Trial {a['trial']} abandoned: {a['abandoned']}.", ""]
    if s.get("ended"):
        lines += [f"**The run ended early: {s['ended']}. The tables are of the trials that finished.**", ""]
    if s.get("timing_warning"):
        lines += [f"**{s['timing_warning']}**", ""]
    if exp == "exp1":
        lines += ["| input | rice (g) | passed | settling (s) | steady-state error (N/s) | max error, input to end (N/s)"
                  " | true shear: settling (s) | true shear: max error (N/s) | shear read / true"
                  " | max Fz true (N) | crush force (N) | dropped | crushed |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for c in s["conditions"]:
            judged = f" ({c['not_judged']} not judged)" if c.get("not_judged") else ""
            lines.append(f"| {c['input']} | {c['mass_g']:g} | {c['passed']}/{c['trials']}{judged}"
                         f" | {_fmt(c['settling_time_s'])}"
                         f" | {_fmt(c['steady_state_error_n_per_s'], 4)} | {_fmt(c['max_error_to_end_n_per_s'], 3)}"
                         f" | {_fmt(c.get('settling_time_true_s'))}"
                         f" | {_fmt(c.get('max_error_during_input_true_n_per_s'), 3)}"
                         f" | {_fmt(c.get('shear_read_over_true'))}"
                         f" | {_fmt(c['max_grasp_force_true_n'])} | {_fmt(c['crush_force_n'], 1)}"
                         f" | {c['dropped']}{_unknown_text(c.get('dropped_unknown', 0))}"
                         f" | {c['crushed']}{_unknown_text(c.get('crushed_unknown', 0))} |")
        p = s["paper"]
        lines += ["", f"Paper: step settling within {p['settling_limit_s']} s (mean {p['settling_mean_s']} s) into"
                  f" +-{p['settling_band_n_per_s']} N/s, steady-state error {p['steady_state_error_n_per_s']} N/s;"
                  f" ramp error under {p['ramp_limit_n_per_s']} N/s from the input's start to the trial's end; never above the {p['crush_force_full_n']} N"
                  " crush force, never dropped. The criteria are on the error the fingertips read, as the"
                  " paper's; the true-shear columns are the same criteria on the world's summed shear"
                  " (simulated rigs), and read / true is how much of its change the fingertips read."]
        lines += ["", *per_trial_lines(s.get("per_trial") or [], p["steady_state_error_n_per_s"])]
    elif exp == "exp2":
        lines += [f"Dropped {s['dropped']}{_unknown_text(s.get('dropped_unknown', 0))}, crushed"
                  f" {s['crushed']}{_unknown_text(s.get('crushed_unknown', 0))} of {s['trials']} (paper: 0 of 20).",
                  f"Normal force before the rotation {_fmt(s['fz_before_rotation_n'])} N, highest during it"
                  f" {_fmt(s['fz_max_during_rotation_n'])} N; rice poured out {_fmt(s['poured_out_g'], 0)} g."]
    else:
        for r in s["runs"]:
            reached = r["waypoints_reached"] if r["waypoints_reached"] is not None else "?"
            followed = "" if r.get("followed_path") is None else f", followed the path: {r['followed_path']}"
            sensed = r.get("release_sensed_s")
            sensed = f"at {sensed:.2f} s" if sensed is not None else "never"
            lines += [f"{r['trial']} ({_verdict(r.get('passed'))}): {reached}/{r['waypoints']} waypoints{followed},"
                      f" release sensed {sensed}, waypoint error"
                      f" {_fmt(r['waypoint_error_mm'], 1)} mm, drift while stationary"
                      f" {_fmt(r['drift_while_stationary_mm'], 2)} mm (while unforced"
                      f" {_fmt(r.get('drift_while_unforced_mm') or {}, 2)} mm), stop time after release"
                      f" {_num(r.get('stop_time_after_release_s'), 2, ' s')}, force MAE vs FT x"
                      f" {_num((r.get('force_mae_vs_ft_n') or {}).get('x'), 3, ' N')},"
                      f" y {_num((r.get('force_mae_vs_ft_n') or {}).get('y'), 3, ' N')}."]
    lines += _missed_lines(s)
    if s.get("verdict"):
        lines += ["", s["verdict"]]
    if s["baselines"]:
        lines += ["", "Baselines (no force feedback / no gravity scaling / constant gain):", ""]
        if any(b.get("crush_force_n") is not None for b in s["baselines"]):
            lines += ["The simulated cup's crush force is calibrated to the paper's reports (about 2 N empty,"
                      " 9 N full; docs/world.md): a baseline that crushes it shows that calibration, not a"
                      " finding. Each baseline's highest Fz is given against that crush force.", ""]
        for b in s["baselines"]:
            keys = {k: v for k, v in b.items() if k in ("grasp_force_true_n", "dropped", "crushed", "passed",
                                                         "waypoints_reached", "drift_while_stationary_mm",
                                                         "drift_after_release_mm", "max_grasp_force_true_n")}
            crush = _against_calibration(b)
            lines.append(f"- {b['trial']}: " + ", ".join([*(f"{k.replace('_', ' ')} {_short(v)}"
                                                            for k, v in keys.items()),
                                                          *([crush] if crush else [])]))
    return "\n".join(lines) + "\n"


def per_trial_lines(rows: list[dict], paper_sse_n_per_s: float) -> list[str]:
    """Each trial's criteria, and its steady-state error against the paper's (a step's; a ramp has none)."""
    if not rows:
        return []
    out = [f"Per trial (steady-state error against the paper's {paper_sse_n_per_s} N/s):", "",
           "| trial | passed | settling (s) | max error, input to end (N/s) | steady-state error (N/s)"
           " | vs paper |", "|---|---|---|---|---|---|"]
    for r in rows:
        sse, within = r.get("steady_state_error_n_per_s"), r.get("steady_state_error_within_paper")
        ratio = (f"{'within' if within else 'above'} ({sse / paper_sse_n_per_s:.1f}x)"
                 if within is not None else "-")
        out.append(f"| {r['trial']} | {_verdict(r.get('passed'))} | {_num(r.get('settling_time_s'), 2)}"
                   f" | {_num(r.get('max_error_to_end_n_per_s'), 3)} | {_num(sse, 4)} | {ratio} |")
    return out


def _against_calibration(b: dict) -> Optional[str]:
    fz, crush = b.get("grasp_force_true_n", b.get("max_grasp_force_true_n")), b.get("crush_force_n")
    if not isinstance(fz, (int, float)) or not isinstance(crush, (int, float)):
        return None
    return (f"highest Fz {fz:.2f} N against the {crush:.2f} N crush force the world is calibrated to"
            f" ({'crushed, as calibrated' if b.get('crushed') else 'not crushed'})")


def _verdict(passed) -> str:
    return {True: "passed", False: "FAILED", None: "not judged"}[passed]


def _short(v):
    """A baseline's value at two decimals (the unit is in its key: ``_n``, ``_mm``)."""
    if isinstance(v, float):
        return _num(v)
    if isinstance(v, dict) and "max" in v:
        return f"max {_num(v['max'])}"
    if isinstance(v, dict) and v.get("n") == 0:
        return "-"
    return str(v)


def write_summary(folder: Path, summary: dict) -> None:
    """``summary.json`` as strict JSON (NaN and infinities as null) and ``summary.md``."""
    (Path(folder) / "summary.json").write_text(json.dumps(finite(summary), indent=2, allow_nan=False,
                                                          default=_plain))
    (Path(folder) / "summary.md").write_text(to_markdown(summary))


def finite(v):
    """``v`` with every NaN and infinity replaced by None (JSON's null), numpy scalars as Python's."""
    if isinstance(v, dict):
        return {k: finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [finite(x) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def _plain(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return str(v)
