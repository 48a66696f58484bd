"""``RunView``: a run's ticks and the fingertips' images, streamed to Rerun off the control loop's thread.

The control loop (through the tick log's listeners) hands each tick's row to ``tick``, which only
appends it to a deque; a writer thread sends the rows as columns every ``flush_s``. One image thread
per fingertip fetches its processed frame (a node's ``image()``, or a lock-step fingertip's last
frame) at ``image_hz`` and logs it, JPEG-compressed, at the newest tick's time.

Entities (all on the ``time`` timeline, the rig's clock in seconds):

- ``fingers/<finger>/image``: the processed frame (240x135 grey)
- ``fingers/<finger>/predicted/{fx_n,fy_n,fz_n}``, ``fingers/<finger>/true/{fy_n,fz_n}``,
  ``fingers/<finger>/ssim``
- ``grasp/{delta_fx_n_per_s,delta_fy_n_per_s,fz_sum_n,true_fz_sum_n,true_fy_sum_n,ssim_mean}``
- ``hand/{position_ticks,command_ticks}``, ``arm/{x_m,y_m,z_m,rx,ry,rz}``
- ``run/trial``: a text line each time the trial or its phase changes

Modes: ``spawn`` (a native viewer, started detached), ``web`` (a gRPC server and the web viewer on
127.0.0.1; the address is printed), ``rrd`` (only the recording). Every mode writes ``view.rrd``.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np

from microtac_farm import FINGERS
from microtac_farm.common.errors import ConfigError

log = logging.getLogger(__name__)

RECORDING = "view.rrd"
TIMELINE = "time"
APP_ID = "microtac_farm"


def view_modes() -> tuple:
    return ("spawn", "web", "rrd")


def _scalar_entities() -> dict:
    """Entity path -> the tick row's column it plots."""
    out = {}
    for f in FINGERS:
        for k in ("fx_n", "fy_n", "fz_n"):
            out[f"fingers/{f}/predicted/{k}"] = f"{f}_{k}"
        for k in ("fy_n", "fz_n"):
            out[f"fingers/{f}/true/{k}"] = f"true_{f}_{k}"
        out[f"fingers/{f}/ssim"] = f"{f}_ssim"
    for k in ("delta_fx_n_per_s", "delta_fy_n_per_s", "fz_sum_n", "ssim_mean"):
        out[f"grasp/{k}"] = k
    for k in ("fz_sum_n", "fy_sum_n"):
        out[f"grasp/true_{k}"] = f"true_{k}"
    out["hand/position_ticks"] = "hand_position_ticks"
    out["hand/command_ticks"] = "hand_command_ticks"
    for k in ("x_m", "y_m", "z_m", "rx", "ry", "rz"):
        out[f"arm/{k}"] = f"arm_{k}"
    return out


SCALARS = _scalar_entities()


def _float(v) -> float:
    if v is None or v == "":
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _blueprint(rrb):
    images = [rrb.Spatial2DView(origin=f"fingers/{f}/image", name=f) for f in FINGERS]
    forces = [rrb.TimeSeriesView(origin=f"fingers/{f}", name=f"{f}: forces, SSIM") for f in FINGERS]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(*images),
            rrb.Horizontal(
                rrb.Grid(*forces),
                rrb.Vertical(rrb.TimeSeriesView(origin="grasp", name="grasp frame"),
                             rrb.TimeSeriesView(origin="hand", name="hand (ticks)"),
                             rrb.TimeSeriesView(origin="arm", name="arm pose"),
                             rrb.TextLogView(origin="run", name="trial and phase")),
            ),
            row_shares=[1, 3],
        ),
        collapse_panels=True,
    )


class RunView:
    """Streams tick rows and fingertip images to a Rerun recording (``folder/view.rrd``)."""

    def __init__(self, folder: Path, name: str, mode: str = "spawn", image_hz: float = 5.0,
                 flush_s: float = 0.1, web_port: int = 0, grpc_port: int = 0):
        if mode not in view_modes():
            raise ConfigError(f"--view {mode!r}: expected one of {', '.join(view_modes())}")
        if not 0 < image_hz <= 60:
            raise ConfigError(f"--view-image-hz must be in (0, 60], got {image_hz:g}")
        try:
            import rerun as rr
            import rerun.blueprint as rrb
        except ImportError as exc:
            raise ConfigError("--view needs rerun-sdk, the optional extra `.[view]`:"
                              " pip install -e '.[view]' (or pip install rerun-sdk)") from exc
        self._rr = rr
        self.folder = Path(folder)
        self.path = self.folder / RECORDING
        self.image_hz, self.flush_s = float(image_hz), float(flush_s)
        self.url: Optional[str] = None
        self.rec = rr.RecordingStream(APP_ID, recording_id=f"{name}-{self.folder.name}")
        blueprint = _blueprint(rrb)
        sinks = [rr.FileSink(self.path)]
        if mode == "spawn":
            port = grpc_port or _free_port()
            rr.spawn(port=port, connect=False, hide_welcome_screen=True)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
        elif mode == "web":
            server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=grpc_port or _free_port())
            sinks.append(server)
            web_port = web_port or _free_port()
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=server.uri)
            self.url = f"http://127.0.0.1:{web_port}/?url={server.uri}"
        self.rec.set_sinks(*sinks, default_blueprint=blueprint)
        self.rec.send_blueprint(blueprint)
        self.rec.send_recording_name(name)
        self._rows: deque = deque()
        self._latest_t = 0.0
        self._context = ("", "")
        self._halt = threading.Event()
        self._threads: list[threading.Thread] = []
        self._fetch_errors: dict = {}
        self._start(self._write_rows, "view-ticks")

    def _start(self, target, name, *args) -> None:
        t = threading.Thread(target=target, args=args, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    # ---- called on the control loop's thread: an append, nothing more -------------------------
    def tick(self, row: dict) -> None:
        self._rows.append(row)

    # ---- the view's own threads -----------------------------------------------------------------
    def add_images(self, finger: str, fetch: Callable[[], Optional[tuple]]) -> None:
        """``fetch()`` returns ``(frame_index, image)`` (uint8 grey) or None; called at ``image_hz``."""
        self._start(self._image_loop, f"view-{finger}", finger, fetch)

    def _image_loop(self, finger: str, fetch) -> None:
        rr, period, last, last_t = self._rr, 1.0 / self.image_hz, None, -math.inf
        entity = f"fingers/{finger}/image"
        while not self._halt.wait(period):
            if self._latest_t - last_t < 0.5 * period:  # a rig far slower than real time: by its clock too
                continue
            try:
                got = fetch()
            except Exception as exc:  # noqa: BLE001 - a node between frames or restarting: said once
                if self._fetch_errors.get(finger) != type(exc).__name__:
                    self._fetch_errors[finger] = type(exc).__name__
                    log.info("view: no image from '%s' (%s: %s); trying again", finger,
                             type(exc).__name__, exc)
                continue
            if got is None or got[0] == last:
                continue
            last, last_t, image = got[0], self._latest_t, np.ascontiguousarray(got[1])
            if image.dtype != np.uint8:
                image = np.clip(image, 0, 255).astype(np.uint8)
            ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])  # frees the GIL
            if not ok:
                continue
            self.rec.set_time(TIMELINE, duration=self._latest_t)
            self.rec.log(entity, rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg"))

    def _write_rows(self) -> None:
        while not self._halt.wait(self.flush_s):
            self._drain()
        self._drain()

    def _drain(self) -> None:
        rows = []
        while self._rows:
            rows.append(self._rows.popleft())
        if not rows:
            return
        rr = self._rr
        times = np.array([_float(r.get("time_s")) for r in rows])
        for r, t in zip(rows, times):
            context = (str(r.get("trial") or ""), str(r.get("phase") or ""))
            if context != self._context and context[0]:
                self._context = context
                self.rec.set_time(TIMELINE, duration=float(t))
                self.rec.log("run/trial", rr.TextLog(f"{context[0]}: {context[1]}" if context[1]
                                                     else context[0]))
        for entity, key in SCALARS.items():
            values = np.array([_float(r.get(key)) for r in rows])
            keep = np.isfinite(values) & np.isfinite(times)
            if keep.any():
                self.rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=times[keep])],
                                      columns=rr.Scalars.columns(scalars=values[keep]))
        finite = times[np.isfinite(times)]
        if finite.size:
            self._latest_t = float(finite[-1])

    def close(self) -> None:
        self._halt.set()
        for t in self._threads:
            t.join(2.0)
        self.rec.flush(timeout_sec=5.0)
        if self.url is None:  # a served view stays up until the process ends
            self.rec.disconnect()


def _free_port() -> int:
    from control_pc.launcher import free_port

    return free_port()


def _node_fetch(uri: str):
    """The node's newest processed frame over Pyro5, on this thread's own proxy."""
    import Pyro5.api

    from microtac_farm.node.sensor import image_from_payload

    holder = {}

    def fetch():
        proxy = holder.get("proxy")
        if proxy is None:
            proxy = holder["proxy"] = Pyro5.api.Proxy(uri)
            proxy._pyroTimeout = 1.0
        payload = proxy.image("processed")
        return payload["frame_index"], image_from_payload(payload)

    return fetch


def attach_node_images(view: RunView, node_uris: dict) -> None:
    for finger, uri in node_uris.items():
        view.add_images(finger, _node_fetch(uri))


def attach_run_view(mode: str, folder: Path, name: str, ticklog, rig, owner, image_hz: float = 5.0,
                    ns: Optional[tuple] = None) -> RunView:
    """A view of ``farm run``: fed by the tick log's rows; images from the lock-step fingertips or
    from the nodes (the embedded default's, or those registered in the farm's name server)."""
    view = RunView(folder, name, mode=mode, image_hz=image_hz)
    ticklog.listeners.append(view.tick)
    tips = getattr(getattr(rig, "rig", None), "fingertips", None)
    if tips is not None and hasattr(tips, "image"):
        for f in FINGERS:
            view.add_images(f, lambda f=f: tips.image(f))
    else:
        uris = dict(getattr(owner, "node_uris", None) or {})
        if not uris and hasattr(rig, "sensor_uris"):  # a live rig: given, pinned, or the name server's
            uris = dict(rig.sensor_uris())
        if not uris and ns is not None:
            from microtac_farm.node.daemon import name_server_proxy

            with name_server_proxy(*ns) as proxy:
                uris = {f: str(proxy.lookup(f"microtac.sensor.{f}")) for f in FINGERS}
        attach_node_images(view, uris)
    if view.url:
        print(f"view: open {view.url} in a browser")
    return view
