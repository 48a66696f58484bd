"""What the person at the console sees: the start line, grouped stale-reading lines, the verdict and
exit status, strict JSON, one trial as a count, errors that blame the flag, help with defaults and
examples, and `farm train`'s --limit and Ctrl-C."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from control_pc.experiments import metrics as m
from control_pc.experiments.config import load_experiment_config
from control_pc.experiments.progress import StaleDigest, start_line, verdict_line
from control_pc.experiments.runner import _OVERRIDE_FLAGS, _plan, strict_json
from control_pc.experiments.summary import _fmt, to_markdown, write_summary
from microtac_farm.common.errors import ConfigError


def _reject_constants(name):
    raise ValueError(f"not strict JSON: {name}")


def test_start_line_says_what_runs_and_about_how_long():
    cfg = load_experiment_config("exp1")
    plan = _plan("exp1", cfg)
    line = start_line("exp1", plan, cfg, "embedded", speed=0.5)
    assert line.startswith(f"exp1: {len(plan)} trials (30 + 2 baselines) on the embedded rig")
    assert "at 0.5x real time" in line and "min" in line
    assert "simulated time" in start_line("exp1", plan, cfg, "lockstep")


def test_stale_events_are_grouped_into_one_line_with_the_time_in_the_trial(caplog):
    clock = [0.0]
    context = {"trial": "step-100g-1", "t": 0.0}
    digest = StaleDigest(lambda: (context["trial"], context["t"]), every_s=10.0, clock=lambda: clock[0])
    loop_log = logging.getLogger("control_pc.control.loop")
    loop_log.addFilter(digest)
    try:
        with caplog.at_level(logging.DEBUG):
            for i in range(26):
                clock[0] = i * 0.9
                context["t"] = 1.0 + i * 0.3
                why = "sensor 'index' (x): newest reading is 209 ms old (limit 200 ms)"
                loop_log.warning("readings refused at t=%.3f s: %s; holding the hand, stopping the arm",
                                 1000.0 + i, why)
                loop_log.info("readings fresh again at t=%.3f s; control resumes", 1000.1 + i)
            loop_log.info("something else")
            loop_log.debug("readings refused at t=%.3f s: %s; holding the hand, stopping the arm", 0.017,
                           "sensor 'index' (x): no reading yet")  # a loop's start: passed on, not counted
            digest.flush()
    finally:
        loop_log.removeFilter(digest)
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.INFO]
    assert not any(line.startswith(("readings refused", "readings fresh")) for line in lines)
    grouped = [line for line in lines if "readings refused" in line]
    assert len(grouped) == 3  # at 10 s, at 20 s of the wall clock, and the rest at flush()
    assert grouped[0].startswith("step-100g-1: readings refused")
    assert [r.levelno for r in caplog.records if "no reading yet" in r.getMessage()] == [logging.DEBUG]
    counts = [int(line.split("refused ")[1].split(" time")[0]) for line in grouped]
    assert counts == [13, 12, 1]
    assert "between 1.0 and 4.6 s into the trial" in grouped[0] and "at 8.5 s into" in grouped[2]
    assert "209 ms old" in grouped[0] and "209 ms old (limit 200 ms)" in grouped[0]
    assert "something else" in lines


def test_verdict_names_the_misses_and_says_the_exit_status():
    results = [{"trial": f"step-100g-{i}", "passed": i != 3} for i in range(1, 7)]
    assert verdict_line(results, 6, False, 1) == (
        "1 of 6 trials missed the paper's criteria (step-100g-3) (exit status 1)")
    line = verdict_line(results[:2], 6, True, 130)
    assert line.startswith("interrupted after 2 of 6 trials") and line.endswith("(exit status 130)")
    unjudged = [{"trial": "a", "passed": True}, {"trial": "b", "passed": None}]
    assert "1 of 2 trials could not be judged" in verdict_line(unjudged, 2, False, 3)
    ended = verdict_line([], 4, False, 4, ended="world died")
    assert ended.startswith("the run ended after 0 of 4 trials: world died")


def test_steady_state_error_ignores_a_nan_tick():
    t = np.arange(0, 3, 1 / 60)
    e = np.full(t.shape, 0.002)
    e[30] = np.nan
    assert m.steady_state_error(t, e, 0.0) == pytest.approx(0.002)


def test_trials_and_summary_are_strict_json(tmp_path):
    text = strict_json({"trial": "x", "settling_time_s": float("inf"), "sse": np.float64("nan"),
                        "nested": {"v": [1.0, float("-inf")]}, "n": np.int64(3)})
    assert json.loads(text, parse_constant=_reject_constants) == {
        "trial": "x", "settling_time_s": None, "sse": None, "nested": {"v": [1.0, None]}, "n": 3}
    drift = {"n": 1, "mean": 0.1542744763, "min": 0.1542744763, "max": 0.1542744763}
    run = {"trial": "lead-1", "passed": False, "waypoints_reached": 6, "waypoints": 7,
           "waypoint_error_mm": {"n": 0}, "drift_while_stationary_mm": drift,
           "stop_time_after_release_s": float("nan"), "force_mae_vs_ft_n": {"x": 0.01, "y": 0.02}}
    summary = {"experiment": "exp3", "trials": 1, "passed_trials": 0, "baselines": [], "paper": {},
               "runs": [run], "trial_results": [{"trial": "lead-1", "passed": False}], "wall_s": float("nan")}
    write_summary(tmp_path, summary)
    back = json.loads((tmp_path / "summary.json").read_text(), parse_constant=_reject_constants)
    assert back["wall_s"] is None and back["runs"][0]["stop_time_after_release_s"] is None
    md = (tmp_path / "summary.md").read_text()
    assert "lead-1 (FAILED)" in md and "0.15 (1 trial)" in md and "0.1542744763" not in md
    assert "Missed the paper's criteria (1):** lead-1" in md


def test_one_trial_is_a_count_and_several_a_range():
    assert _fmt(m.summarise([0.3])) == "0.30 (1 trial)"
    assert _fmt(m.summarise([0.3, 0.5, float("nan")])) == "0.40 (0.30-0.50, 2 trials)"
    assert _fmt(m.summarise([])) == "-"


def test_exp1_table_marks_the_missed_trials():
    from control_pc.experiments.summary import summarise_run

    cfg = load_experiment_config("exp1", overrides={"masses_g": [100], "inputs": ["step"], "trials": 2})
    rs = [{"trial": f"step-100g-{i}", "input": "step", "mass_g": 100.0, "passed": i == 1, "dropped": False,
           "crushed": False, "settling_time_s": 0.2 * i} for i in (1, 2)]
    md = to_markdown(summarise_run("exp1", cfg, rs, wall_s=1.0, loop_stats={}))
    assert "| step | 100 | 1/2 |" in md and "Missed the paper's criteria (1):** step-100g-2" in md


def test_a_bad_flag_is_blamed_not_the_config_file():
    with pytest.raises(ConfigError) as exc:
        load_experiment_config("exp1", overrides={"masses_g": [-100.0]}, sources=_OVERRIDE_FLAGS)
    assert str(exc.value).startswith("--masses -100: ") and "exp1.yaml" not in str(exc.value)


def test_a_bad_config_file_is_blamed_with_its_line(tmp_path):
    bad = tmp_path / "exp1.yaml"
    bad.write_text("masses_g: [100]\ntrials: 0\n")
    with pytest.raises(ConfigError, match="exp1.yaml"):
        load_experiment_config("exp1", bad, overrides={"trials": None}, sources=_OVERRIDE_FLAGS)
    from microtac_farm.node.config import load_sensor_config

    sensor = tmp_path / "index.yaml"
    sensor.write_text("finger: index\nsource:\n  type: replay\n  path: x\nmodle: null\n")
    with pytest.raises(ConfigError) as exc:
        load_sensor_config(sensor)
    assert f"{sensor}, line 5" in str(exc.value) and "did you mean 'model'" in str(exc.value)


def test_a_set_typo_names_the_override_and_the_closest_key():
    from microtac_farm.node.config import SensorConfig, check_override_key

    check_override_key(SensorConfig, "source.rate_hz")
    check_override_key(SensorConfig, "source.world.ns_port")  # through a union of source configs
    check_override_key(SensorConfig, "source.path")  # a key of another source type
    with pytest.raises(ConfigError, match=r"unknown key 'rate_hs' in source; did you mean 'source.rate_hz'"):
        check_override_key(SensorConfig, "source.rate_hs")
    with pytest.raises(ConfigError, match="did you mean 'model'"):
        check_override_key(SensorConfig, "modle.weights")


def test_a_set_typo_on_the_command_line_blames_the_override(capsys):
    from control_pc.cli import main

    assert main(["sensor", "--config", "configs/sensors/index.yaml", "--set", "source.rate_hs=30"]) == 2


def test_every_option_has_help_with_its_default_and_every_command_ends_with_examples():
    from control_pc.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, command in sub.choices.items():
        missing = [a.option_strings or a.dest for a in command._actions if not a.help]
        assert not missing, f"farm {name}: no help for {missing}"
        epilog = command.epilog or ""
        assert "example" in epilog and f"farm {name}" in epilog, f"farm {name}: no examples"
        assert f"farm {name}" in command.format_help().rstrip().split("\n\n")[-1]  # the help ends with it
    run = sub.choices["run"].format_help()
    assert "(default: 60.0)" in " ".join(run.split())  # --rate-hz shows its default


def test_train_limit_and_ctrl_c_saves_the_best_finished_epoch(tmp_path, monkeypatch):
    from control_pc.cli import build_parser
    from microtac_farm.learning import commands, training
    from microtac_farm.node.model.weights import load_weights
    from tests.test_learning import make_tiny

    for part in ("train", "val"):
        make_tiny(tmp_path / "data" / "index" / part, seed=1 if part == "val" else 0)
    loaded = []
    real_load = commands.__dict__.get("load_dataset")
    from microtac_farm.learning import datasets

    load = datasets.load_dataset

    def spy(*a, **k):
        ds = load(*a, **k)
        loaded.append(len(ds))
        return ds

    monkeypatch.setattr(datasets, "load_dataset", spy)
    calls = {"n": 0}
    real_eval = training.evaluate_loss

    def ctrl_c_in_the_second_epoch(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real_eval(*a, **k)

    monkeypatch.setattr(training, "evaluate_loss", ctrl_c_in_the_second_epoch)
    args = build_parser().parse_args(
        ["train", "--strategy", "individual", "--data", str(tmp_path / "data"), "--sensors", "index",
         "--epochs", "5", "--filters", "4,4,4", "--dense", "16", "--size", "64,36", "--limit", "20",
         "--late-fraction", "0", "--out", str(tmp_path / "w")])  # one validation loss an epoch
    assert real_load is None  # the command imports it where it runs: the spy is what it gets
    assert commands.run_train(args) == 130
    assert loaded == [20, 20]
    meta, _state = load_weights(tmp_path / "w" / "individual" / "index" / "model.pt")
    assert meta.training["interrupted"] is True and meta.training["best_epoch"] == 0
    assert len(meta.training["history"]) == 1


def test_eval_with_a_wrong_weights_path_names_the_flag(tmp_path, caplog):
    from control_pc.cli import main

    with caplog.at_level(logging.ERROR):
        assert main(["eval", "--weights", str(tmp_path / "nope.pt"), "--data", str(tmp_path)]) == 2
    message = " ".join(r.getMessage() for r in caplog.records)
    assert f"--weights {tmp_path / 'nope.pt'}: no such file" in message and "model: null" not in message
