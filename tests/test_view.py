"""The live view: a short run's ``view.rrd`` read back with Rerun's own reader, and the web viewer
opened in headless Chromium."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun", reason="the live view needs the optional extra .[view] (rerun-sdk)")
from rerun.chunk import RrdReader  # noqa: E402

from control_pc.view.live import SCALARS, RunView  # noqa: E402
from microtac_farm import FINGERS  # noqa: E402
from tests.helpers import apt_install  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def entity_rows(path: Path) -> dict:
    counts: dict = {}
    for chunk in RrdReader(path).stream():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts


def _finite(v: str) -> bool:
    try:
        return math.isfinite(float(v))
    except ValueError:
        return False


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_short_lockstep_run_keeps_a_recording_of_every_tick(tmp_path):
    cmd = [sys.executable, "-m", "control_pc.cli", "run", "exp1", "--rig", "lockstep", "--trials", "1",
           "--masses", "300", "--inputs", "step", "--no-baselines", "--view", "rrd", "--out", str(tmp_path)]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=580)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    folder = next((tmp_path / "exp1").iterdir())
    counts = entity_rows(folder / "view.rrd")
    with open(folder / "ticks.csv", newline="") as fh:
        ticks = list(csv.DictReader(fh))
    # every scalar: one row per tick that had a value, exactly as the tick log has them
    for entity, column in SCALARS.items():
        expected = sum(_finite(r[column]) for r in ticks)
        assert counts.get(f"/{entity}", 0) == expected, entity
    assert counts["/fingers/index/predicted/fz_n"] > 400  # the trial's ~500 ticks, not a handful
    for f in FINGERS:
        assert counts.get(f"/fingers/{f}/image", 0) >= 5, f
    contexts = []
    for r in ticks:
        c = (r["trial"], r["phase"])
        if r["trial"] and (not contexts or contexts[-1] != c):
            contexts.append(c)
    assert counts["/run/trial"] == len(contexts)
    assert "farm view" in done.stdout and (folder / "view.rrd").stat().st_size > 0


def _twin_frames() -> dict:
    from microtac_farm.node.config import ProcessingConfig
    from microtac_farm.node.processing import process_frame
    from microtac_farm.sim.twin.geometry import make_sensor_params
    from microtac_farm.sim.twin.sensor import TwinSensor

    return {f: process_frame(TwinSensor(make_sensor_params(f, 0)).reference_frame(add_noise=False),
                             ProcessingConfig()) for f in FINGERS}


def test_view_writes_images_and_ticks_off_the_callers_thread(tmp_path):
    frames = _twin_frames()
    view = RunView(tmp_path, "unit", mode="rrd", image_hz=50.0, flush_s=0.02)
    for f in FINGERS:
        view.add_images(f, lambda f=f: (int(time.monotonic() * 100), frames[f]))
    for i in range(30):
        view.tick({"time_s": i / 60, "trial": "t1", "phase": "a" if i < 15 else "b",
                   "index_fz_n": 0.1 * i, "delta_fy_n_per_s": None if i % 2 else 0.01})
        time.sleep(0.01)
    view.close()
    counts = entity_rows(tmp_path / "view.rrd")
    assert counts["/fingers/index/predicted/fz_n"] == 30
    assert counts["/grasp/delta_fy_n_per_s"] == 15  # the ticks without a value are left out
    assert counts["/run/trial"] == 2
    assert all(counts.get(f"/fingers/{f}/image", 0) >= 1 for f in FINGERS)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_web_viewer_shows_the_five_fingertip_images(tmp_path):
    import cv2

    from control_pc.launcher import free_port, wait_port
    from control_pc.view.open import web_url
    from tests.cdp import HeadlessChromium, chromium

    if chromium() is None:
        apt_install("chromium")
    assert chromium() is not None, "apt-get installed chromium, but it is not on PATH"
    frames = _twin_frames()
    view = RunView(tmp_path, "web-check", mode="rrd", image_hz=20.0, flush_s=0.02)
    for f in FINGERS:
        view.add_images(f, lambda f=f: (int(time.monotonic() * 20), frames[f]))
    for i in range(60):
        view.tick({"time_s": i / 60, "trial": "t1", "phase": "hold", f"{FINGERS[0]}_fz_n": 1.0})
        time.sleep(0.02)
    view.close()
    web, grpc = free_port(), free_port()
    server = subprocess.Popen([sys.executable, "-m", "control_pc.cli", "view", str(tmp_path), "--web",
                               "--port", str(web), "--grpc-port", str(grpc)], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              env=dict(os.environ, RERUN_ANALYTICS="false"))
    try:
        assert wait_port("127.0.0.1", web, timeout_s=60, proc=server), "the web viewer did not start"
        found, shot = {}, None
        with HeadlessChromium(web_url(web, grpc)) as browser:
            deadline = time.monotonic() + 400
            while time.monotonic() < deadline and len(found) < len(FINGERS):
                time.sleep(10)
                shot = cv2.imdecode(np.frombuffer(browser.screenshot(), np.uint8), cv2.IMREAD_GRAYSCALE)
                found = {}
                for f in FINGERS:  # each fingertip's own frame (each twin's pins sit differently)
                    for scale in np.linspace(0.8, 1.4, 13):  # the panels show 240x135 at about 1.1x
                        t = cv2.resize(frames[f], None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                        score = cv2.matchTemplate(shot, t, cv2.TM_CCOEFF_NORMED)
                        _lo, best, _at_lo, at = cv2.minMaxLoc(score)
                        if best > 0.6 and best > found.get(f, (0, 0))[1]:
                            found[f] = (at[0], best)
        if shot is not None:
            cv2.imwrite(str(tmp_path / "screenshot.png"), shot)
        assert sorted(found) == sorted(FINGERS), (f"fingertip images found in the page: {found}"
                                                  f" (screenshot: {tmp_path / 'screenshot.png'})")
        xs = [found[f][0] for f in FINGERS]
        assert xs == sorted(xs) and min(np.diff(xs)) > 100  # five panels, thumb to little, side by side
    finally:
        server.terminate()
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(10)
        if server.stdout is not None:
            server.stdout.close()


def test_farm_view_names_a_folder_without_a_recording(tmp_path):
    from control_pc.view.open import recording_path
    from microtac_farm.common.errors import ConfigError

    with pytest.raises(ConfigError, match="without --view"):
        recording_path(str(tmp_path))




def _descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _running(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_farm_view_stopped_by_sigterm_leaves_no_viewer_running(tmp_path):
    from control_pc.launcher import free_port, wait_port
    from tests.helpers import wait_until

    view = RunView(tmp_path, "stop-check", mode="rrd", image_hz=20.0, flush_s=0.02)
    view.tick({"time_s": 0.0, "trial": "t1", "phase": "hold", f"{FINGERS[0]}_fz_n": 1.0})
    view.close()
    web = free_port()
    server = subprocess.Popen([sys.executable, "-m", "control_pc.cli", "view", str(tmp_path), "--web",
                               "--port", str(web)], cwd=REPO, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env=dict(os.environ, RERUN_ANALYTICS="false"))
    try:
        assert wait_port("127.0.0.1", web, timeout_s=60, proc=server), "the web viewer did not start"
        viewers = _descendants(server.pid)
        assert viewers, "farm view started no viewer process"
        server.terminate()
        assert server.wait(30) == 130
        assert wait_until(lambda: not any(_running(p) for p in viewers), 15), \
            [Path(f"/proc/{p}/cmdline").read_bytes() for p in viewers if _running(p)]
    finally:
        if server.poll() is None:
            server.kill()
