"""CLI subcommands of this package (registered into `farm` by control_pc.cli).

Examples::

    farm twin-check                                   # outputs/twin_check/<timestamp>/
    farm twin-check --n 100 --fingers index,ring --real ../shared/data/tactip_real
    farm twin-record --out recordings                 # regenerate the committed recordings

``twin-check`` runs ``twin.validate``'s checks on both real sensors and the twin's sensors and writes
``real_vs_twin.png`` (real frames, the twin's grey frames and the same after the lab's adaptive
threshold, out of and in contact), ``checks.png`` (SSIM against depth, displacement against shear,
the twin's shear sweep past slip), ``table.md``/``table.csv`` (per sensor), ``summary.json`` and
``log.txt``. ``twin-record`` writes ``<out>/<finger>/`` for each finger (see ``twin.recordings``).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import shutil
import time
from pathlib import Path
from typing import Optional

import numpy as np

from microtac_farm.common.runs import run_folder

log = logging.getLogger("farm.twin")
DEFAULT_REAL = "../shared/data/tactip_real"
# a straight press with a little shear for the "in contact" panels
TWIN_CONTACT_POSE = {"z_mm": 3.0, "x_mm": 1.0}


def _progress(iterable, desc: str, total: Optional[int] = None):
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, total=total, unit="frame", leave=False, dynamic_ncols=True)


def resolve_real(path: Optional[str]) -> Path:
    """The real data folder: as given, else ``../shared/data/tactip_real`` from the working folder or
    from the source checkout (the data is not shipped with the package)."""
    from microtac_farm import resources

    if path:
        return Path(path)
    here = Path(DEFAULT_REAL)
    return here if here.is_dir() else (resources.CHECKOUT / DEFAULT_REAL).resolve()


# -- running the checks -----------------------------------------------------------------------------
def run_checks(real_root: Path, fingers: list[str], n: int = 300, seed: int = 0, sensor_seed: int = 0,
               sweep_z_mm: float = 1.5, progress: bool = True) -> dict:
    """All analyses. ``real``: one ``SensorAnalysis`` per real sensor (``n`` random frames);
    ``real_straight``: SSIM of every straight-press frame of each real sensor; ``twin``: per finger
    the grey and the lab-thresholded analyses of ``n`` random poses; ``depth_sweeps``: the same
    for straight presses; ``sweeps``: the shear sweeps past slip."""
    from microtac_farm.sim.twin import validate as v

    def bar(desc, total):
        return (lambda it: _progress(it, desc, total)) if progress else None

    out: dict = {"real": [], "real_straight": {}, "twin": [], "depth_sweeps": [], "sweeps": []}
    for split in v.real_sensors(real_root):
        name = split.parent.name
        log.info("real sensor %s: %d random frames from %s, and its straight presses", name, n, split)
        out["real"].append(v.analyse_real(split, n, seed, progress=bar(name, n)))
        out["real_straight"][name] = v.real_straight_presses(split)
    if not out["real"]:
        log.warning("no real data at %s: the twin's checks run alone", real_root)
    for finger in fingers:
        log.info("twin %s: %d poses from the paper's ranges, straight presses, a shear sweep", finger, n)
        out["twin"].extend(v.analyse_twin_sample(finger, n, seed, sensor_seed,
                                                 progress=bar(f"twin {finger}", n)))
        out["depth_sweeps"].extend(v.analyse_twin_depth_sweep(finger, sensor_seed=sensor_seed))
        out["sweeps"].append(v.analyse_twin_shear_sweep(finger, z_mm=sweep_z_mm, sensor_seed=sensor_seed))
    return out


def summarise(results: dict) -> dict:
    from microtac_farm.sim.twin import validate as v

    straight = {name: dict(r) for name, r in results["real_straight"].items()}
    for a in results["depth_sweeps"]:
        rel = v.ssim_depth_relation(a.labels["pose_z"], a.stats["ssim"])
        rel.update(z_mm=a.labels["pose_z"].tolist(), ssim=a.stats["ssim"].tolist(),
                   markers=a.stats["markers"].tolist(), reference=a.reference_note)
        straight[a.name] = rel
    for rel in straight.values():
        rel["ssim_at_1_2_3_mm"] = v.ssim_at_depths(rel.get("z_mm", []), rel.get("ssim", []))
    return {
        "sensors": [v.summarise_sensor(a) for a in results["real"] + results["twin"]],
        "straight_presses": straight,
        "shear_sweeps": [v.summarise_shear_sweep(a) for a in results["sweeps"]],
    }


# -- the table ------------------------------------------------------------------------------------
TABLE_COLUMNS = [
    ("sensor", "sensor"),
    ("frames", "frames"),
    ("reference", "reference"),
    ("markers_reference", "markers (reference)"),
    ("markers_per_frame", "markers per frame: median [min-max]"),
    ("spearman_ssim_z", "Spearman(SSIM, z), random poses"),
    ("spearman_ssim_z_straight", "Spearman(SSIM, z), straight presses"),
    ("ssim_straight_1_2_3", "SSIM of straight presses at z = 1 / 2 / 3 mm"),
    ("spearman_disp_shear", "Spearman(net displacement, shear magnitude), random poses"),
    ("r2_shear_tilt", "R^2 of the net displacement vector on shear / on tilt, random poses"),
    ("disp_source", "displacement data"),
    ("disp_small_px", "net displacement at small shear (px)"),
    ("disp_large_px", "net displacement at large shear (px)"),
    ("saturation", "saturation (1 - slope high / slope low)"),
    ("slip_onset_mm", "slip onset (mm, contact model)"),
]


def _f(x, fmt="{:.2f}") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def table_rows(summary: dict) -> list[dict]:
    sweeps = {s["sensor"].split(" (")[0]: s for s in summary["shear_sweeps"]}
    straight = summary["straight_presses"]
    rows = []
    for s in summary["sensors"]:
        base = s["sensor"].split(" (")[0]
        z, d = s["ssim_vs_z"], s["displacement_vs_shear"]
        st = straight.get(s["sensor"])
        if st is not None and s["kind"] == "real":
            straight_note = f" (n = {st['n']})"
        else:
            straight_note = " (sweep)" if st is not None else ""
        m = s["markers"]
        row = {
            "sensor": s["sensor"], "frames": s["frames"],
            "reference": "stand-in (lowest z)" if s["reference"].startswith("no no-contact") else
            ("no-contact, lab threshold" if "lab threshold" in s["reference"] else "no-contact"),
            "markers_reference": s["reference_markers"],
            "markers_per_frame": f"{m['median']:.0f} [{m['min']}-{m['max']}]",
            "spearman_ssim_z": _f(z["spearman"]),
            "spearman_ssim_z_straight": (_f(st["spearman"]) + straight_note) if st else "-",
            "ssim_straight_1_2_3": " / ".join(_f(x) for x in st["ssim_at_1_2_3_mm"]) if st else "-",
            "spearman_disp_shear": _f(d["spearman"]),
            "r2_shear_tilt": f"{_f(s['net_vector_r2']['shear'])} / {_f(s['net_vector_r2']['tilt'])}",
            "disp_source": "random poses, binned by shear",
            "disp_small_px": _f(d["small_px"], "{:.1f}"), "disp_large_px": _f(d["large_px"], "{:.1f}"),
            "saturation": _f(d["saturation"]), "slip_onset_mm": "-",
        }
        if s["kind"] == "twin" and "lab threshold" not in s["sensor"] and base in sweeps:
            sw = sweeps[base]
            row.update(disp_source=f"shear sweep at z = {sw['z_mm']:g} mm",
                       disp_small_px=f"{_f(sw['small_px'], '{:.1f}')} at {sw['small_at_mm']:.2f} mm",
                       disp_large_px=f"{_f(sw['large_px'], '{:.1f}')} at {sw['large_at_mm']:.2f} mm",
                       saturation=_f(sw["saturation"]), slip_onset_mm=_f(sw["slip_onset_mm"]))
        rows.append(row)
    return rows


def write_table(rows: list[dict], folder: Path) -> None:
    with open(folder / "table.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, [k for k, _ in TABLE_COLUMNS])
        writer.writeheader()
        writer.writerows(rows)
    lines = ["| " + " | ".join(h for _, h in TABLE_COLUMNS) + " |",
             "|" + "---|" * len(TABLE_COLUMNS)]
    lines += ["| " + " | ".join(str(r[k]) for k, _ in TABLE_COLUMNS) + " |" for r in rows]
    (folder / "table.md").write_text("\n".join(lines) + "\n")


# -- figures --------------------------------------------------------------------------------------
REAL_STYLES = [("#c0392b", "o"), ("#e67e22", "s"), ("#8e44ad", "^")]
TWIN_COLOURS = ["#1f77b4", "#2ca02c", "#9467bd", "#17becf", "#7f7f7f"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "legend.fontsize": 7,
                         "axes.spines.top": False, "axes.spines.right": False})
    return plt


def _real_contact_frame(split: Path):
    """A straight deep press of a real sensor: the deepest frame with small tilt and shear."""
    from microtac_farm.common.recordings import load_frame, read_recording

    rec = read_recording(split, check_files=False)
    z, rx, ry = rec.column("pose_z"), rec.column("pose_Rx"), rec.column("pose_Ry")
    shear = np.hypot(rec.column("shear_x"), rec.column("shear_y"))
    ok = (np.abs(rx) < 8) & (np.abs(ry) < 8) & (shear < 1.5)
    i = int(np.argmax(np.where(ok, z, -np.inf))) if ok.any() else int(np.argmax(z))
    return load_frame(rec.images[i]), (f"z = {z[i]:.1f} mm, Rx {rx[i]:.0f}, Ry {ry[i]:.0f} deg,"
                                       f" shear {shear[i]:.1f} mm")


def plot_real_vs_twin(real_root: Path, fingers: list[str], path: Path, sensor_seed: int = 0) -> None:
    """Real frames (no contact or stand-in, in contact) and, for up to two twin sensors, grey and
    lab-thresholded frames out of and in contact; each titled with its detected marker count."""
    from microtac_farm.sim.twin import validate as v
    from microtac_farm.sim.twin.contact import ContactPose
    from microtac_farm.sim.twin.geometry import make_sensor_params
    from microtac_farm.sim.twin.sensor import TwinSensor

    plt = _plt()

    def panel(img, title, count_on=None):
        n = len(v.detect_markers(img if count_on is None else count_on))
        return img, f"{title}\n{n} markers detected"

    panels = []
    row = []
    for split in v.real_sensors(real_root):
        ref, _note, stand_in = v.real_reference(split)
        name = split.parent.name
        row.append(panel(ref, f"{name}: " + ("no contact (image_0)" if stand_in is None
                                             else f"lowest z, stand-in ({stand_in})")))
        img, what = _real_contact_frame(split)
        row.append(panel(img, f"{name}: in contact\n{what}"))
    if row:
        panels.append(row)
    pose = ContactPose(**TWIN_CONTACT_POSE)
    what = f"z = {pose.z_mm:g} mm, shear x = {pose.x_mm:g} mm"
    for finger in fingers[:2]:
        sensor = TwinSensor(make_sensor_params(finger, sensor_seed))
        free = sensor.reference_frame(add_noise=True)
        pressed, _ = sensor.observe(pose)
        panels.append([
            panel(v.lab_crop(free, sensor), f"twin {finger}: no contact\n(grey, dome crop)", free),
            panel(v.lab_crop(pressed, sensor), f"twin {finger}: in contact (grey)\n{what}", pressed),
            panel(v.lab_threshold(free, sensor), f"twin {finger}: no contact\nlab threshold [61, 5]"),
            panel(v.lab_threshold(pressed, sensor), f"twin {finger}: in contact, lab threshold\n{what}"),
        ])
    ncols = max(len(r) for r in panels)
    fig, axes = plt.subplots(len(panels), ncols, figsize=(3.2 * ncols, 3.9 * len(panels) + 0.4),
                             squeeze=False)
    for r, row in enumerate(panels):
        for c in range(ncols):
            ax = axes[r][c]
            ax.axis("off")
            if c < len(row):
                img, title = row[c]
                ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="antialiased")
                ax.set_title(title, fontsize=7.5)
    fig.suptitle("Real TacTip frames (Bristol lab; thresholded, 420x420) and the microTac twin's frames"
                 " (1280x720 grey, cropped to the dome; and after the lab's threshold)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.97), h_pad=2.0)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _line(ax, rel, colour, marker, label, ls="-", spacing=1.0, fill=True, min_count=3):
    c = np.array(rel["centres"])
    m, lo, hi = (np.array(rel[k], float) / spacing for k in ("median", "q25", "q75"))
    ok = np.array(rel["count"]) >= min_count
    ax.plot(c[ok], m[ok], ls=ls, marker=marker, ms=3.5, color=colour, label=label, lw=1.4)
    if fill:
        ax.fill_between(c[ok], lo[ok], hi[ok], color=colour, alpha=0.12, lw=0)


def plot_checks(results: dict, summary: dict, path: Path) -> None:
    """(a) SSIM against z on random poses, (b) on straight presses, (c) net displacement against
    shear on random poses, (d) the twin's shear sweep past slip."""
    from matplotlib.lines import Line2D

    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(13, 9.5))
    (ax_a, ax_b), (ax_c, ax_d) = axes
    by_name = {s["sensor"]: s for s in summary["sensors"]}
    grey = [a for a in results["twin"] if "lab threshold" not in a.name]
    thr = [a for a in results["twin"] if "lab threshold" in a.name]
    colour_of = {a.name: TWIN_COLOURS[i % len(TWIN_COLOURS)] for i, a in enumerate(grey)}

    # (a) SSIM vs z, random poses
    for (colour, marker), a in zip(REAL_STYLES, results["real"]):
        rel = by_name[a.name]["ssim_vs_z"]
        ref = " (stand-in ref.)" if a.reference_note.startswith("no no-contact") else ""
        _line(ax_a, rel, colour, marker, f"{a.name}{ref}: rho = {rel['spearman']:.2f}")
    for a in grey:
        rel = by_name[a.name]["ssim_vs_z"]
        _line(ax_a, rel, colour_of[a.name], None, f"{a.name}, grey: rho = {rel['spearman']:.2f}", fill=False)
    for a in thr:
        rel = by_name[a.name]["ssim_vs_z"]
        base = a.name.replace(" (lab threshold)", "")
        _line(ax_a, rel, colour_of.get(base, "k"), None, f"{base}, thresholded: rho = {rel['spearman']:.2f}",
              ls="--", fill=False)
    ax_a.set(xlabel="depth z (mm)", ylabel="SSIM to the reference (240x135)", ylim=(0, 1.02),
             title="(a) SSIM against depth, random poses (medians per bin; IQR shaded)")
    ax_a.legend(loc="lower left")

    # (b) straight presses
    straight = summary["straight_presses"]
    for (colour, marker), a in zip(REAL_STYLES, results["real"]):
        st = straight.get(a.name)
        if st and st.get("n", 0) >= 3:
            ax_b.scatter(st["z_mm"], st["ssim"], s=9, color=colour, alpha=0.35, lw=0)
            _line(ax_b, st, colour, marker, f"{a.name}: tilt < {st['max_tilt_deg']:g} deg, shear <"
                  f" {st['max_shear_mm']:g} mm (n = {st['n']}): rho = {st['spearman']:.2f}", fill=False,
                  min_count=2)
    for a in results["depth_sweeps"]:
        st = straight[a.name]
        thresholded = "lab threshold" in a.name
        base = a.name.replace(" (lab threshold)", "")
        kind = "thresholded" if thresholded else "grey"
        ax_b.plot(st["z_mm"], st["ssim"], color=colour_of.get(base, "k"), ls="--" if thresholded else "-",
                  lw=1.4, label=f"{base}, {kind}: rho = {st['spearman']:.2f}")
    ax_b.set(xlabel="depth z (mm)", ylabel="SSIM to the reference (240x135)", ylim=(0, 1.02),
             title="(b) SSIM against depth, straight presses (twin: no tilt, no shear)")
    ax_b.legend(loc="lower left")

    # (c) displacement vs shear, random poses, in marker spacings
    for (colour, marker), a in zip(REAL_STYLES, results["real"]):
        rel = by_name[a.name]["displacement_vs_shear"]
        _line(ax_c, rel, colour, marker, f"{a.name}: rho = {rel['spearman']:.2f}", spacing=a.spacing_px)
    for a in grey:
        s = by_name[a.name]
        rel, truth = s["displacement_vs_shear"], s["displacement_vs_shear_truth"]
        _line(ax_c, rel, colour_of[a.name], None, f"{a.name}, detected: rho = {rel['spearman']:.2f}",
              spacing=a.spacing_px, fill=False)
        if truth:
            _line(ax_c, truth, colour_of[a.name], None,
                  f"{a.name}, model (truth): rho = {truth['spearman']:.2f}", ls=":", spacing=a.spacing_px,
                  fill=False)
    ax_c.set(xlabel="shear magnitude |(shear_x, shear_y)| (mm)",
             ylabel="net marker displacement (marker spacings)",
             title="(c) net marker displacement against shear, random poses")
    ax_c.legend(loc="upper left")

    # (d) the twin's shear sweeps past slip
    for sw in summary["shear_sweeps"]:
        colour = colour_of.get(sw["sensor"].split(" (")[0], "k")
        x = np.array(sw["shear_mm"])
        ax_d.plot(x, sw["net_px"], color=colour, lw=1.8)
        ax_d.plot(x, sw["truth_net_px"], color="k", lw=0.8, ls=":")
        ax_d.plot(x, sw["net_nn_px"], color=colour, lw=0.9, ls="--", alpha=0.7)
        ax_d.axvline(sw["slip_onset_mm"], color=colour, lw=0.9, ls="-.", alpha=0.8)
    handles = [Line2D([], [], color=colour_of.get(sw["sensor"].split(" (")[0], "k"), lw=1.8,
                      label=f"{sw['sensor'].split(' (')[0]}: slip at {sw['slip_onset_mm']:.2f} mm")
               for sw in summary["shear_sweeps"]]
    handles += [Line2D([], [], color="0.3", lw=1.8, label="detected, propagated NN matching"),
                Line2D([], [], color="k", lw=0.8, ls=":", label="model's marker motion (truth)"),
                Line2D([], [], color="0.3", lw=0.9, ls="--", label="plain NN matching (< half a spacing)"),
                Line2D([], [], color="0.3", lw=0.9, ls="-.", label="slip onset s* = 1.5 mu Fz / k_t")]
    z = summary["shear_sweeps"][0]["z_mm"] if summary["shear_sweeps"] else float("nan")
    ax_d.set(xlabel="shear x (mm)", ylabel="net marker displacement (px, 1280x720 frame)",
             title=f"(d) twin: shear sweep at z = {z:g} mm, past slip")
    ax_d.legend(handles=handles, loc="lower right")
    for ax in axes.flat:
        ax.grid(alpha=0.3, lw=0.5)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


# -- commands -------------------------------------------------------------------------------------
def cmd_twin_check(args) -> int:
    from microtac_farm import FINGERS

    fingers = [f.strip() for f in args.fingers.split(",")] if args.fingers else list(FINGERS)
    unknown = [f for f in fingers if f not in FINGERS]
    if unknown:
        from microtac_farm.common.errors import ConfigError

        raise ConfigError(f"--fingers: {unknown} not among {list(FINGERS)}")
    real_root = resolve_real(args.real)
    folder = run_folder(args.out, "twin_check")
    handler = logging.FileHandler(folder / "log.txt")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s"))
    handler.setLevel(logging.INFO)
    logging.getLogger().addHandler(handler)
    level = log.level
    if log.getEffectiveLevel() > logging.INFO:  # the log file gets the progress whatever the console's level
        log.setLevel(logging.INFO)
    try:
        t0 = time.monotonic()
        log.info("twin-check: real data %s, fingers %s, n = %d, run folder %s", real_root, fingers,
                 args.n, folder)
        results = run_checks(real_root, fingers, n=args.n, seed=args.seed, sensor_seed=args.sensor_seed,
                             sweep_z_mm=args.sweep_z, progress=not args.no_progress)
        summary = summarise(results)
        summary["settings"] = {"real": str(real_root), "fingers": fingers, "n": args.n, "seed": args.seed,
                               "sensor_seed": args.sensor_seed, "sweep_z_mm": args.sweep_z,
                               "ssim_processing": "grey, bilinear to 240x135 (the node's)",
                               "elapsed_s": round(time.monotonic() - t0, 1)}
        rows = table_rows(summary)
        write_table(rows, folder)
        plot_real_vs_twin(real_root, fingers, folder / "real_vs_twin.png", args.sensor_seed)
        plot_checks(results, summary, folder / "checks.png")
        (folder / "summary.json").write_text(json.dumps(_finite(summary), indent=2, default=_plain))
        for r in rows:
            log.info("%s: markers %s (ref %s), Spearman(SSIM, z) %s, displacement %s -> %s px,"
                     " saturation %s", r["sensor"], r["markers_per_frame"], r["markers_reference"],
                     r["spearman_ssim_z"], r["disp_small_px"], r["disp_large_px"], r["saturation"])
        print((folder / "table.md").read_text())
        if args.docs:
            docs = Path(args.docs)
            docs.mkdir(parents=True, exist_ok=True)
            for name in ("real_vs_twin.png", "checks.png", "table.md"):
                shutil.copy(folder / name, docs / name)
            log.info("copied the figures and the table to %s", docs)
        print(f"wrote {folder}/ (real_vs_twin.png, checks.png, table.md, table.csv, summary.json, log.txt)")
    finally:
        logging.getLogger().removeHandler(handler)
        handler.close()
        log.setLevel(level)
    return 0


def _finite(x):
    """NaN and infinities -> None, so that summary.json is strict JSON."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def _plain(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def cmd_twin_record(args) -> int:
    from microtac_farm import FINGERS
    from microtac_farm.sim.twin.recordings import folder_size_bytes, write_twin_recordings

    fingers = [f.strip() for f in args.fingers.split(",")] if args.fingers else list(FINGERS)
    from tqdm import tqdm

    written = write_twin_recordings(args.out, fingers, seed=args.seed,
                                    progress=lambda it: tqdm(it, desc="twin-record", unit="finger"))
    total = 0
    for finger, root in written.items():
        size = folder_size_bytes(root)
        total += size
        print(f"{finger:<7} {root}  {size / 1e6:.2f} MB")
    print(f"total {total / 1e6:.2f} MB in {len(written)} recordings")
    return 0


def register(subparsers) -> None:
    """Add this package's subcommands to the `farm` command's subparsers."""
    c = subparsers.add_parser("twin-check", help="check the microTac twin against the real TacTip frames")
    c.add_argument("--out", default="outputs", help="writes <out>/twin_check/<timestamp>/")
    c.add_argument("--real", default=None, help=f"real data folder (default {DEFAULT_REAL})")
    c.add_argument("--n", type=int, default=300, help="frames per real sensor and poses per twin sensor")
    c.add_argument("--fingers", default=None, help="twin sensors, comma-separated (default all five)")
    c.add_argument("--seed", type=int, default=0, help="seed of the frame sample and the twin's poses")
    c.add_argument("--sensor-seed", type=int, default=0, help="the twin sensors' manufacturing seed")
    c.add_argument("--sweep-z", type=float, default=1.5, help="depth of the twin's shear sweep (mm)")
    c.add_argument("--docs", default=None, help="also copy the figures and table.md into this folder")
    c.add_argument("--no-progress", action="store_true", help="no progress bars")
    c.set_defaults(func=cmd_twin_check)

    r = subparsers.add_parser("twin-record", help="regenerate the twin's recordings (lab layout)")
    r.add_argument("--out", default="recordings", help="writes <out>/<finger>/")
    r.add_argument("--fingers", default=None, help="comma-separated (default all five)")
    r.add_argument("--seed", type=int, default=0, help="the twin sensors' manufacturing seed")
    r.set_defaults(func=cmd_twin_record)
