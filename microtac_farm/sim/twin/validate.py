"""Checks of the microTac twin against real TacTip frames: markers, SSIM against depth, marker
displacement against shear.

The same three checks run on both real sensors in ``../shared/data/tactip_real`` (``cr_tactip``,
``franka_tactip_1``: binary 0/255 frames, the lab's adaptive threshold and circle mask already
applied) and on the twin's sensors (grey 1280x720 frames):

(a) markers: OpenCV blob detection (``cv2.SimpleBlobDetector``), with parameters per image type
    (``BINARY_BLOBS`` for the lab's thresholded frames, ``GREY_BLOBS`` for the twin's grey frames);
    the count per frame. The twin has 217 pins; the real TacTips have their own (larger) counts.
(b) SSIM against the no-contact reference as a function of depth z, computed as a sensor node does
    (grey, bilinear to 240x135, ``processing.SSIMReference``): medians per z bin and the Spearman
    correlation (``scipy.stats.spearmanr``), which should be clearly negative. ``franka_tactip_1``
    has no no-contact frame: its lowest-z frame stands in (and is said so in the results).
(c) marker displacement against the shear magnitude |(shear_x, shear_y)|: the detected markers are
    matched to the reference's and the *net* displacement (the length of the mean displacement
    vector, px; the press's outward push cancels in it, the shear does not) is binned by shear.
    Two matchings: plain mutual nearest neighbour within half a marker spacing (``match_nearest``;
    it cannot follow a marker further than that and aliases to the neighbouring one), and
    nearest neighbour propagated from the rim inwards (``match_propagated``: each marker is looked
    for where its matched neighbours say it went; follows displacements of several spacings while
    neighbours move alike). For the twin a fixed-depth sweep of shear goes past slip, with the
    model's own marker motion (``TwinSensor.marker_displacement_px``) as ground truth and the slip
    onset from the contact model (s* = 1.5 mu Fz / k_t).

Pure functions of arrays here (detection, matching, relations, per-frame analysis); frame sources
(reading the real data, rendering the twin) are the generator functions at the end; plotting and the
CLI live in ``twin.commands``.

Example::

    ref = TwinSensor(make_sensor_params("index")).reference_frame()
    len(detect_markers(ref))                                          # 217
    ssim_depth_relation(z, ssim)["spearman"]                          # < -0.9 on the twin
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import spearmanr

from microtac_farm.common.recordings import load_frame, read_recording
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.processing import SSIMReference, process_frame
from microtac_farm.node.processing.pipeline import adaptive_threshold, circle_mask
from microtac_farm.sim.twin.contact import ContactPose, normal_force_n, tangential_stiffness_n_per_mm
from microtac_farm.sim.twin.geometry import make_sensor_params
from microtac_farm.sim.twin.sensor import TwinSensor

#: how a sensor node processes frames for SSIM (the paper: grey, bilinear to 240x135)
NODE_PROCESSING = ProcessingConfig(size=(240, 135), interpolation="bilinear")
#: the lab's processing of cr_tactip (processed_image_params.json): a 420x420 crop of the dome,
#: adaptive threshold [61, 5], circle mask of radius 210
LAB_SIZE, LAB_THRESHOLD, LAB_MASK_RADIUS = 420, (61, 5), 210
#: the paper's collection ranges (Table: pose and shear ranges)
PAPER_RANGES = {"z_mm": (0.0, 4.0), "alpha_deg": (-20.0, 20.0), "beta_deg": (-20.0, 20.0),
                "x_mm": (-2.0, 2.0), "y_mm": (-2.0, 2.0)}


# -- (a) markers -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class BlobSettings:
    """Parameters of ``cv2.SimpleBlobDetector`` for white markers on a dark skin."""

    min_threshold: float
    max_threshold: float
    threshold_step: float
    min_repeatability: int
    min_area: float  # px^2
    max_area: float
    min_circularity: float
    min_convexity: float
    min_inertia_ratio: float
    min_dist_between_blobs: float  # px

    def detector(self) -> cv2.SimpleBlobDetector:
        p = cv2.SimpleBlobDetector_Params()
        p.filterByColor, p.blobColor = True, 255
        p.minThreshold, p.maxThreshold = float(self.min_threshold), float(self.max_threshold)
        p.thresholdStep, p.minRepeatability = float(self.threshold_step), int(self.min_repeatability)
        p.filterByArea, p.minArea, p.maxArea = True, float(self.min_area), float(self.max_area)
        p.filterByCircularity, p.minCircularity = True, float(self.min_circularity)
        p.filterByConvexity, p.minConvexity = True, float(self.min_convexity)
        p.filterByInertia, p.minInertiaRatio = True, float(self.min_inertia_ratio)
        p.minDistBetweenBlobs = float(self.min_dist_between_blobs)
        return cv2.SimpleBlobDetector_create(p)


#: the lab's binary frames (420x420 dome, markers about 11 px across): one threshold suffices; the
#: shape filters drop the torn bits of skin edge the threshold leaves at the rim
BINARY_BLOBS = BlobSettings(min_threshold=127, max_threshold=129, threshold_step=1, min_repeatability=1,
                            min_area=15, max_area=600, min_circularity=0.6, min_convexity=0.85,
                            min_inertia_ratio=0.4, min_dist_between_blobs=4)
#: the twin's grey 1280x720 frames (skin ~30, markers ~200, markers 16-25 px across): a ladder of
#: thresholds, a blob must appear on two of them
GREY_BLOBS = BlobSettings(min_threshold=60, max_threshold=200, threshold_step=10, min_repeatability=2,
                          min_area=40, max_area=5000, min_circularity=0.6, min_convexity=0.8,
                          min_inertia_ratio=0.4, min_dist_between_blobs=8)

_DETECTORS: dict[BlobSettings, cv2.SimpleBlobDetector] = {}


def is_binary(image: np.ndarray) -> bool:
    """True for the lab's thresholded frames (only 0 and 255)."""
    return bool(np.all((image == 0) | (image == 255)))


def blob_settings_for(image: np.ndarray) -> BlobSettings:
    return BINARY_BLOBS if is_binary(image) else GREY_BLOBS


def detect_markers(image: np.ndarray, settings: Optional[BlobSettings] = None) -> np.ndarray:
    """Marker centres (N, 2) in px (x, y) of a grey or binary frame; parameters by image type
    unless ``settings`` is given."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    settings = settings or blob_settings_for(image)
    detector = _DETECTORS.get(settings)
    if detector is None:
        detector = _DETECTORS[settings] = settings.detector()
    keypoints = detector.detect(np.ascontiguousarray(image))
    return np.array([k.pt for k in keypoints], dtype=float).reshape(-1, 2)


def marker_spacing(points: np.ndarray) -> float:
    """Median distance from each marker to its nearest neighbour (px)."""
    if len(points) < 2:
        return float("nan")
    d, _ = cKDTree(points).query(points, k=2)
    return float(np.median(d[:, 1]))


# -- matching markers to the reference's ------------------------------------------------------------
def match_nearest(reference: np.ndarray, points: np.ndarray, max_dist: float) -> np.ndarray:
    """Displacement (N_ref, 2) of each reference marker to its mutual nearest detection within
    ``max_dist`` px; NaN where unmatched."""
    disp = np.full(reference.shape, np.nan)
    if len(points) == 0 or len(reference) == 0:
        return disp
    dist, j = cKDTree(points).query(reference, distance_upper_bound=max_dist)
    ok = np.isfinite(dist)
    back = cKDTree(reference).query(points[j[ok]])[1]
    idx = np.where(ok)[0]
    mutual = idx[back == idx]
    disp[mutual] = points[j[mutual]] - reference[mutual]
    return disp


def match_propagated(reference: np.ndarray, points: np.ndarray, spacing: float,
                     seed_radius: float = 0.8, seed_gate: float = 0.3, gate: float = 0.4,
                     neighbourhood: float = 1.6) -> np.ndarray:
    """Nearest-neighbour matching propagated from the rim inwards.

    Seeds: reference markers in the outer ring (beyond ``seed_radius`` of the pattern's radius, where
    the skin is held by the tip body) whose mutual nearest detection is within ``seed_gate``
    spacings. Then, repeatedly, an unmatched marker is looked for at its reference position plus the
    mean displacement of its matched neighbours (within ``neighbourhood`` spacings), taking the
    nearest free detection within ``gate`` spacings; markers with most matched neighbours go first.
    Returns displacements (N_ref, 2), NaN where unmatched."""
    n = len(reference)
    disp = np.full((n, 2), np.nan)
    if len(points) == 0 or n == 0 or not np.isfinite(spacing):
        return disp
    owner = np.full(len(points), -1)
    tree_p, tree_r = cKDTree(points), cKDTree(reference)
    r = np.linalg.norm(reference - reference.mean(axis=0), axis=1)
    dist, j = tree_p.query(reference)
    back = tree_r.query(points)[1]
    for i in np.where((r >= seed_radius * r.max()) & (dist < seed_gate * spacing))[0]:
        if back[j[i]] == i and owner[j[i]] < 0:
            disp[i] = points[j[i]] - reference[i]
            owner[j[i]] = i
    neighbours = tree_r.query_ball_point(reference, neighbourhood * spacing)
    k = min(3, len(points))
    changed = True
    while changed:
        changed = False
        matched = ~np.isnan(disp[:, 0])
        candidates = []
        for i in np.where(~matched)[0]:
            nb = [m for m in neighbours[i] if m != i and matched[m]]
            if nb:
                candidates.append((-len(nb), -r[i], i, nb))
        candidates.sort()
        for _, _, i, nb in candidates:
            predicted = reference[i] + disp[nb].mean(axis=0)
            dd, jj = tree_p.query(predicted, k=k)
            for q, jx in zip(np.atleast_1d(dd), np.atleast_1d(jj)):
                if q < gate * spacing and owner[jx] < 0:
                    disp[i] = points[jx] - reference[i]
                    owner[jx] = i
                    changed = True
                    break
    return disp


def displacement_summary(disp: np.ndarray) -> dict:
    """``net_px``: length of the mean displacement vector (``mean_vector_px``); ``mean_px``: mean
    length; ``matched``: how many reference markers were matched."""
    ok = ~np.isnan(disp[:, 0])
    if not ok.any():
        return {"net_px": float("nan"), "mean_px": float("nan"), "matched": 0,
                "mean_vector_px": (float("nan"), float("nan"))}
    d = disp[ok]
    mean = d.mean(axis=0)
    return {"net_px": float(np.linalg.norm(mean)), "mean_px": float(np.linalg.norm(d, axis=1).mean()),
            "matched": int(ok.sum()), "mean_vector_px": (float(mean[0]), float(mean[1]))}


# -- relations ----------------------------------------------------------------------------------
def binned_medians(x: np.ndarray, y: np.ndarray, edges: np.ndarray) -> dict:
    """Median, quartiles and count of ``y`` in each bin of ``x`` (NaN for empty bins)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    which = np.clip(np.digitize(x, edges) - 1, 0, len(edges) - 2)
    inside = (x >= edges[0]) & (x <= edges[-1])
    med, q25, q75, count = [], [], [], []
    for b in range(len(edges) - 1):
        v = y[inside & (which == b)]
        count.append(int(v.size))
        med.append(float(np.median(v)) if v.size else float("nan"))
        q25.append(float(np.percentile(v, 25)) if v.size else float("nan"))
        q75.append(float(np.percentile(v, 75)) if v.size else float("nan"))
    return {"edges": [float(e) for e in edges], "centres": [float(c) for c in (edges[:-1] + edges[1:]) / 2],
            "median": med, "q25": q25, "q75": q75, "count": count}


def spearman(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.isfinite(x) & np.isfinite(y)
    if keep.sum() < 3 or np.ptp(x[keep]) == 0 or np.ptp(y[keep]) == 0:
        return float("nan"), float("nan")
    res = spearmanr(x[keep], y[keep])
    return float(res.statistic if hasattr(res, "statistic") else res[0]), float(res.pvalue)


def _edges(x: np.ndarray, n_bins: int, lo: Optional[float] = None, hi: Optional[float] = None) -> np.ndarray:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    lo = float(x.min()) if lo is None else lo
    hi = float(x.max()) if hi is None else hi
    return np.linspace(lo, hi if hi > lo else lo + 1.0, n_bins + 1)


def ssim_depth_relation(z_mm: np.ndarray, ssim: np.ndarray, n_bins: int = 8) -> dict:
    """SSIM medians per z bin, Spearman(SSIM, z), and whether the binned medians never rise."""
    out = binned_medians(z_mm, ssim, _edges(z_mm, n_bins))
    out["spearman"], out["p_value"] = spearman(z_mm, ssim)
    med = np.array([m for m, c in zip(out["median"], out["count"]) if c >= 3])
    out["monotonic_falling"] = bool(med.size >= 2 and np.all(np.diff(med) <= 0.005))
    out["n"] = int(np.isfinite(np.asarray(ssim, float)).sum())
    return out


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    keep = np.isfinite(x) & np.isfinite(y)
    if keep.sum() < 2 or np.ptp(x[keep]) == 0:
        return float("nan")
    return float(np.polyfit(x[keep], y[keep], 1)[0])


def shear_displacement_relation(shear_mm: np.ndarray, disp_px: np.ndarray, n_bins: int = 8,
                                split_mm: Optional[float] = None) -> dict:
    """Displacement medians per shear bin; ``small``/``large``: medians of the first/last non-empty
    bin; ``saturation`` = 1 - slope above ``split_mm`` / slope below it (binned medians; default
    split: the middle of the shear range): 0 for a straight line, 1 for a flat top."""
    shear_mm, disp_px = np.asarray(shear_mm, float), np.asarray(disp_px, float)
    out = binned_medians(shear_mm, disp_px, _edges(shear_mm, n_bins, lo=0.0))
    out["spearman"], out["p_value"] = spearman(shear_mm, disp_px)
    c, m = np.array(out["centres"]), np.array(out["median"])
    filled = np.isfinite(m)
    out["small_px"] = float(m[filled][0]) if filled.any() else float("nan")
    out["large_px"] = float(m[filled][-1]) if filled.any() else float("nan")
    out["small_at_mm"] = float(c[filled][0]) if filled.any() else float("nan")
    out["large_at_mm"] = float(c[filled][-1]) if filled.any() else float("nan")
    split = float(split_mm) if split_mm is not None else 0.5 * (out["edges"][0] + out["edges"][-1])
    lo = c <= split
    slope_lo, slope_hi = _slope(c[lo], m[lo]), _slope(c[~lo], m[~lo])
    out["split_mm"] = split
    out["slope_low_px_per_mm"], out["slope_high_px_per_mm"] = slope_lo, slope_hi
    out["saturation"] = (float(1.0 - slope_hi / slope_lo)
                         if np.isfinite(slope_lo) and np.isfinite(slope_hi) and abs(slope_lo) > 1e-9
                         else float("nan"))
    out["n"] = int((np.isfinite(shear_mm) & np.isfinite(disp_px)).sum())
    return out


# -- per-frame analysis -------------------------------------------------------------------------
@dataclass
class Reference:
    """The no-contact (or stand-in) reference of a sensor, prepared once."""

    image: np.ndarray
    markers: np.ndarray
    spacing_px: float
    ssim: SSIMReference
    note: str
    processing: ProcessingConfig = NODE_PROCESSING

    @classmethod
    def from_image(cls, image: np.ndarray, note: str = "no-contact frame",
                   processing: ProcessingConfig = NODE_PROCESSING) -> Reference:
        markers = detect_markers(image)
        return cls(image, markers, marker_spacing(markers), SSIMReference(process_frame(image, processing)),
                   note, processing)


@dataclass
class FrameStats:
    markers: int
    ssim: float
    net_px: float  # propagated matching
    mean_px: float
    matched: int
    net_nn_px: float  # plain nearest neighbour within half a spacing
    matched_nn: int
    net_dx_px: float  # the mean displacement vector (propagated matching), image x and y
    net_dy_px: float


def analyse_frame(image: np.ndarray, ref: Reference) -> FrameStats:
    """Markers, SSIM (node processing) and displacement of one frame against ``ref``."""
    pts = detect_markers(image)
    score = ref.ssim.score(process_frame(image, ref.processing))
    prop = displacement_summary(match_propagated(ref.markers, pts, ref.spacing_px))
    nn = displacement_summary(match_nearest(ref.markers, pts, 0.5 * ref.spacing_px))
    return FrameStats(len(pts), score, prop["net_px"], prop["mean_px"], prop["matched"], nn["net_px"],
                      nn["matched"], *prop["mean_vector_px"])


@dataclass
class SensorAnalysis:
    """Per-frame results of one sensor's sample, with its labels."""

    name: str
    kind: str  # "real" | "twin"
    reference_note: str
    reference_markers: int
    spacing_px: float
    image_size: tuple[int, int]  # (width, height)
    labels: dict[str, np.ndarray]  # pose_z, pose_Rx, pose_Ry, shear_x, shear_y (+ forces for the twin)
    stats: dict[str, np.ndarray]  # FrameStats fields as arrays
    extra: dict = field(default_factory=dict)

    @property
    def shear_mm(self) -> np.ndarray:
        return np.hypot(self.labels["shear_x"], self.labels["shear_y"])


class Collector:
    """Accumulates ``analyse_frame`` results and labels of one sensor's frames (frames are not kept)."""

    def __init__(self, name: str, kind: str, ref: Reference):
        self.name, self.kind, self.ref = name, kind, ref
        self.rows: list[FrameStats] = []
        self.labels: dict[str, list[float]] = {}
        self.size = (0, 0)

    def add(self, image: np.ndarray, labels: dict) -> FrameStats:
        row = analyse_frame(image, self.ref)
        self.rows.append(row)
        self.size = (image.shape[1], image.shape[0])
        for k, v in labels.items():
            self.labels.setdefault(k, []).append(float(v))
        return row

    def result(self) -> SensorAnalysis:
        stats = {f: np.array([getattr(r, f) for r in self.rows], dtype=float)
                 for f in FrameStats.__dataclass_fields__}
        return SensorAnalysis(self.name, self.kind, self.ref.note, len(self.ref.markers), self.ref.spacing_px,
                              self.size, {k: np.array(v) for k, v in self.labels.items()}, stats)


def analyse_frames(name: str, kind: str, ref: Reference, frames: Iterable[tuple[np.ndarray, dict]],
                   progress: Optional[Callable[[Iterable], Iterable]] = None) -> SensorAnalysis:
    """Run ``analyse_frame`` over ``(image, labels)`` pairs (a stream: frames are not kept)."""
    collector = Collector(name, kind, ref)
    for image, labels in (progress(frames) if progress else frames):
        collector.add(image, labels)
    return collector.result()


def explained_variance(vectors: np.ndarray, predictors: np.ndarray) -> float:
    """R^2 of a least-squares affine fit of ``vectors`` (N, 2) on ``predictors`` (N, k): the share
    of the net displacement's variance the labels explain, whatever the axes' signs and rotation."""
    keep = np.all(np.isfinite(vectors), axis=1) & np.all(np.isfinite(predictors), axis=1)
    y, x = vectors[keep], predictors[keep]
    if len(y) <= x.shape[1] + 1:
        return float("nan")
    design = np.c_[x, np.ones(len(x))]
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    total = ((y - y.mean(axis=0)) ** 2).sum()
    return float(1.0 - ((y - design @ coef) ** 2).sum() / total) if total > 0 else float("nan")


def summarise_sensor(a: SensorAnalysis, n_bins: int = 8) -> dict:
    """The numbers of checks (a)-(c) for one sensor's sample."""
    m = a.stats["markers"]
    return {
        "sensor": a.name, "kind": a.kind, "frames": int(len(m)), "image_size": list(a.image_size),
        "reference": a.reference_note, "reference_markers": a.reference_markers,
        "spacing_px": a.spacing_px,
        "markers": {"median": float(np.median(m)), "min": int(m.min()), "max": int(m.max())},
        "ssim_vs_z": ssim_depth_relation(a.labels["pose_z"], a.stats["ssim"], n_bins),
        "displacement_vs_shear": shear_displacement_relation(a.shear_mm, a.stats["net_px"], n_bins),
        "displacement_vs_shear_nn": shear_displacement_relation(a.shear_mm, a.stats["net_nn_px"], n_bins),
        "displacement_vs_shear_truth": (
            shear_displacement_relation(a.shear_mm, a.stats["truth_net_px"], n_bins)
            if "truth_net_px" in a.stats else None),
        "matched_fraction": float(np.median(a.stats["matched"]) / max(a.reference_markers, 1)),
        "matched_fraction_nn": float(np.median(a.stats["matched_nn"]) / max(a.reference_markers, 1)),
        # what else moves the markers: correlations of the net displacement with each label
        "net_displacement_spearman": {k: spearman(np.abs(v) if k != "pose_z" else v, a.stats["net_px"])[0]
                                      for k, v in a.labels.items() if k.startswith(("pose_", "shear_"))},
        "net_displacement_vs_tilt_spearman": spearman(np.hypot(a.labels["pose_Rx"], a.labels["pose_Ry"]),
                                                      a.stats["net_px"])[0],
        # R^2 of the mean displacement vector on the labels (affine least squares)
        "net_vector_r2": {
            name: explained_variance(np.c_[a.stats["net_dx_px"], a.stats["net_dy_px"]],
                                     np.c_[tuple(a.labels[k] for k in keys)])
            for name, keys in (("shear", ("shear_x", "shear_y")), ("tilt", ("pose_Rx", "pose_Ry")),
                               ("shear+tilt+z", ("shear_x", "shear_y", "pose_Rx", "pose_Ry", "pose_z")))},
    }


# -- the twin: slip onset, sweeps -------------------------------------------------------------------
def slip_onset_mm(sensor: TwinSensor, z_mm: float) -> float:
    """Shear at which the twin's contact starts to slide at depth ``z_mm``: s* = 1.5 mu Fz / k_t."""
    p = sensor.contact_params
    kt = tangential_stiffness_n_per_mm(z_mm, p)
    return float(1.5 * p.friction_coefficient * normal_force_n(z_mm, p) / kt) if kt > 0 else float("nan")


def dome_centre_px(sensor: TwinSensor) -> np.ndarray:
    """Image position of the dome's axis (the principal point)."""
    return sensor.project(np.array([[0.0, 0.0, sensor.tip_radius_mm]]))[0][0]


def lab_crop(frame: np.ndarray, sensor: TwinSensor, size: int = LAB_SIZE,
             mask_radius: float = LAB_MASK_RADIUS) -> np.ndarray:
    """A square crop of the twin's dome, area-resized to ``size`` x ``size`` so that the dome's rim
    falls at ``mask_radius`` (as the lab's 420x420 crops of cr_tactip's camera)."""
    cx, cy = dome_centre_px(sensor)
    half = sensor.dome_radius_px() * (size / 2) / mask_radius
    x0, y0 = int(round(cx - half)), int(round(cy - half))
    side = int(round(2 * half))
    pad = max(0, -x0, -y0, x0 + side - frame.shape[1], y0 + side - frame.shape[0])
    border = int(np.median(frame[:, :8]))  # the dark tip body outside the dome
    padded = cv2.copyMakeBorder(frame, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=border)
    crop = padded[y0 + pad:y0 + pad + side, x0 + pad:x0 + pad + side]
    return cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)


def lab_threshold(frame: np.ndarray, sensor: TwinSensor, size: int = LAB_SIZE,
                  threshold: tuple[int, int] = LAB_THRESHOLD,
                  mask_radius: float = LAB_MASK_RADIUS) -> np.ndarray:
    """A twin frame processed as the lab processed cr_tactip's: ``lab_crop``, the lab's adaptive
    threshold (Gaussian block 61, C 5) and circle mask: a 0/255 frame comparable with the real ones."""
    return circle_mask(adaptive_threshold(lab_crop(frame, sensor, size, mask_radius), *threshold),
                       mask_radius)


def random_poses(n: int, seed: int = 0, ranges: Optional[dict] = None) -> list[ContactPose]:
    """Poses drawn uniformly from the paper's collection ranges (z, alpha, beta, x, y)."""
    ranges = ranges or PAPER_RANGES
    rng = np.random.default_rng(seed)
    cols = {k: rng.uniform(lo, hi, n) for k, (lo, hi) in ranges.items()}
    return [ContactPose(**{k: float(v[i]) for k, v in cols.items()}) for i in range(n)]


def pose_labels(pose: ContactPose, contact=None) -> dict:
    out = {"pose_z": pose.z_mm, "pose_Rx": pose.alpha_deg, "pose_Ry": pose.beta_deg,
           "shear_x": pose.x_mm, "shear_y": pose.y_mm}
    if contact is not None:
        out.update(fx_n=contact.fx_n, fy_n=contact.fy_n, fz_n=contact.fz_n, slip_mm=contact.slip_mm)
    return out


def twin_frames(sensor: TwinSensor, poses: Iterable[ContactPose],
                truth: Optional[list] = None) -> Iterator[tuple[np.ndarray, dict]]:
    """Render each pose (with the twin's camera noise); with ``truth`` (a list), also append the
    model's net marker displacement (px) of each frame to it."""
    for pose in poses:
        frame, contact = sensor.observe(pose)
        if truth is not None:
            d = sensor.marker_displacement_px(contact)
            truth.append(float(np.linalg.norm(d.mean(axis=0))))
        yield frame, pose_labels(pose, contact)


def twin_reference(sensor: TwinSensor) -> Reference:
    return Reference.from_image(sensor.reference_frame(), note="the twin's no-contact frame (noise-free)")


def analyse_twin_poses(finger: str, poses: list[ContactPose], name: str, sensor_seed: int = 0,
                       progress=None, thresholded: bool = True) -> list[SensorAnalysis]:
    """Render ``poses`` with the finger's twin (camera noise on) and analyse the grey frames and,
    with ``thresholded``, the same frames after the lab's processing (``lab_threshold``: binary, as
    the real frames). The grey analysis's ``stats["truth_net_px"]`` is the model's own net marker
    displacement of each frame."""
    sensor = TwinSensor(make_sensor_params(finger, sensor_seed))
    views = [(Collector(name, "twin", twin_reference(sensor)), None)]
    if thresholded:
        ref = Reference.from_image(lab_threshold(sensor.reference_frame(), sensor),
                                   note="the twin's no-contact frame (noise-free), lab threshold")
        views.append((Collector(f"{name} (lab threshold)", "twin", ref), lab_threshold))
    truth: list = []
    frames = twin_frames(sensor, poses, truth)
    for frame, labels in (progress(frames) if progress else frames):
        for collector, transform in views:
            collector.add(frame if transform is None else transform(frame, sensor), labels)
    out = [c.result() for c, _ in views]
    out[0].stats["truth_net_px"] = np.array(truth)
    return out


def analyse_twin_sample(finger: str, n: int = 300, seed: int = 0, sensor_seed: int = 0,
                        progress=None, thresholded: bool = True) -> list[SensorAnalysis]:
    """The twin's analogue of a real collection: ``n`` poses from the paper's ranges (grey and,
    with ``thresholded``, lab-thresholded analyses)."""
    return analyse_twin_poses(finger, random_poses(n, seed), f"twin {finger}", sensor_seed, progress,
                              thresholded)


def analyse_twin_depth_sweep(finger: str, depths_mm: Optional[np.ndarray] = None, sensor_seed: int = 0,
                             thresholded: bool = True) -> list[SensorAnalysis]:
    """Straight presses (no tilt, no shear), 0 to 4 mm in steps of 0.25 mm."""
    depths = np.linspace(0.0, 4.0, 17) if depths_mm is None else np.asarray(depths_mm, float)
    return analyse_twin_poses(finger, [ContactPose(z_mm=float(z)) for z in depths], f"twin {finger}",
                              sensor_seed, thresholded=thresholded)


def analyse_twin_shear_sweep(finger: str, z_mm: float = 1.5, past_slip: float = 2.0, steps: int = 33,
                             sensor_seed: int = 0, direction_deg: float = 0.0) -> SensorAnalysis:
    """Shear at fixed depth ``z_mm`` from 0 to ``past_slip`` times the slip onset, along
    ``direction_deg``; ``extra`` holds the slip onset and the model's ground truth."""
    sensor = TwinSensor(make_sensor_params(finger, sensor_seed))
    onset = slip_onset_mm(sensor, z_mm)
    shears = np.linspace(0.0, past_slip * onset, steps)
    c, s = math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg))
    poses = [ContactPose(z_mm=z_mm, x_mm=float(v * c), y_mm=float(v * s)) for v in shears]
    truth: list = []
    a = analyse_frames(f"twin {finger} (shear sweep, z = {z_mm:g} mm)", "twin", twin_reference(sensor),
                       twin_frames(sensor, poses, truth))
    a.stats["truth_net_px"] = np.array(truth)
    slipping = a.labels["slip_mm"] > 0
    a.extra = {"z_mm": z_mm, "slip_onset_mm": onset,
               "first_slipping_shear_mm": float(a.shear_mm[slipping][0]) if slipping.any() else None,
               "friction_coefficient": sensor.contact_params.friction_coefficient}
    return a


def summarise_shear_sweep(a: SensorAnalysis) -> dict:
    """Growth and saturation along a twin sweep, split at the model's slip onset."""
    onset = a.extra["slip_onset_mm"]
    shear, meas, truth = a.shear_mm, a.stats["net_px"], a.stats["truth_net_px"]
    before = (shear > 0) & (shear <= onset)
    after = shear > onset

    def sat(y):
        lo, hi = _slope(shear[shear <= onset], y[shear <= onset]), _slope(shear[after], y[after])
        return float(1 - hi / lo) if np.isfinite(lo) and np.isfinite(hi) and abs(lo) > 1e-9 else float("nan")

    ok = np.isfinite(meas)
    return {
        "sensor": a.name, **a.extra, "frames": int(len(shear)), "shear_mm": shear.tolist(),
        "net_px": meas.tolist(), "net_nn_px": a.stats["net_nn_px"].tolist(), "truth_net_px": truth.tolist(),
        "markers": {"median": float(np.median(a.stats["markers"])), "min": int(a.stats["markers"].min())},
        "matched_min": int(a.stats["matched"].min()),
        "max_error_vs_truth_px": float(np.max(np.abs(meas[ok] - truth[ok]))) if ok.any() else float("nan"),
        "slope_before_slip_px_per_mm": _slope(shear[before | (shear == 0)], meas[before | (shear == 0)]),
        "slope_after_slip_px_per_mm": _slope(shear[after], meas[after]),
        "saturation": sat(meas), "saturation_truth": sat(truth), "saturation_nn": sat(a.stats["net_nn_px"]),
        "small_px": float(meas[1]) if len(meas) > 1 else float("nan"), "small_at_mm": float(shear[1]),
        "at_onset_px": float(np.interp(onset, shear, meas)), "large_px": float(meas[-1]),
        "large_at_mm": float(shear[-1]), "spearman_before_slip": spearman(shear[before], meas[before])[0],
    }


# -- the real data --------------------------------------------------------------------------------
REAL_LABELS = ("pose_z", "pose_Rx", "pose_Ry", "shear_x", "shear_y")


def real_sensors(real_root: Path) -> list[Path]:
    """The split folders of the real sensors (``<root>/<sensor>/train``) that exist."""
    real_root = Path(real_root)
    return [p / "train" for p in sorted(real_root.iterdir()) if (p / "train" / "targets.csv").exists()] \
        if real_root.is_dir() else []


def real_reference(split: Path) -> tuple[np.ndarray, str, Optional[str]]:
    """The no-contact reference (``image_0.png``) or, when there is none, the lowest-z frame as a
    stand-in: (image, note, name of the stand-in frame so that samples leave it out)."""
    rec = read_recording(split, check_files=False)
    if rec.reference_image is not None:
        return load_frame(rec.reference_image), "image_0.png (no-contact frame)", None
    z = rec.column("pose_z")
    i = int(np.argmin(z))
    name = rec.images[i].name
    return (load_frame(rec.images[i]),
            f"no no-contact frame in the data: stand-in {name}, the lowest-z frame (z = {z[i]:.2f} mm,"
            " still in contact)", name)


def real_frames(split: Path, n: int = 300, seed: int = 0,
                exclude: Optional[str] = None) -> tuple[list[Path], Iterator[tuple[np.ndarray, dict]]]:
    """``n`` frames drawn at random (seeded) from a real split, with their labels, as a stream."""
    with open(Path(split) / "targets.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["sensor_image"] != exclude]
    rng = np.random.default_rng(seed)
    pick = [rows[i] for i in sorted(rng.choice(len(rows), size=min(n, len(rows)), replace=False))]
    paths = [Path(split) / "processed_images" / r["sensor_image"] for r in pick]

    def stream():
        for path, r in zip(paths, pick):
            yield load_frame(path), {k: float(r[k]) for k in REAL_LABELS}

    return paths, stream()


def real_straight_presses(split: Path, max_tilt_deg: float = 10.0, max_shear_mm: float = 2.0,
                          processing: ProcessingConfig = NODE_PROCESSING) -> dict:
    """SSIM against depth over *every* frame of a split whose tilt (|(Rx, Ry)|) and shear are small:
    the real counterpart of the twin's straight presses (SSIM only, so the whole split is cheap)."""
    image, note, stand_in = real_reference(split)
    ref = SSIMReference(process_frame(image, processing))
    with open(Path(split) / "targets.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["sensor_image"] != stand_in
                and math.hypot(float(r["pose_Rx"]), float(r["pose_Ry"])) < max_tilt_deg
                and math.hypot(float(r["shear_x"]), float(r["shear_y"])) < max_shear_mm]
    z = np.array([float(r["pose_z"]) for r in rows])
    ssim = np.array([ref.score(process_frame(load_frame(Path(split) / "processed_images" / r["sensor_image"]),
                                             processing)) for r in rows])
    out = ssim_depth_relation(z, ssim) if len(rows) >= 3 else {"spearman": float("nan"), "n": len(rows)}
    out.update(z_mm=z.tolist(), ssim=ssim.tolist(), max_tilt_deg=max_tilt_deg, max_shear_mm=max_shear_mm,
               reference=note)
    return out


def ssim_at_depths(z_mm: np.ndarray, ssim: np.ndarray, depths=(1.0, 2.0, 3.0),
                   half_width: float = 0.5) -> list:
    """Median SSIM of the frames within ``half_width`` of each depth (NaN where none)."""
    z_mm, ssim = np.asarray(z_mm, float), np.asarray(ssim, float)
    out = []
    for d in depths:
        v = ssim[np.abs(z_mm - d) <= half_width + 1e-9]
        out.append(float(np.median(v)) if v.size else float("nan"))
    return out


def analyse_real(split: Path, n: int = 300, seed: int = 0, progress=None) -> SensorAnalysis:
    image, note, stand_in = real_reference(split)
    ref = Reference.from_image(image, note)
    _, frames = real_frames(split, n, seed, exclude=stand_in)
    a = analyse_frames(Path(split).parent.name, "real", ref, frames, progress)
    a.extra = {"split": str(split), "stand_in": stand_in}
    return a
