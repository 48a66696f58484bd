"""Scoring a model on a labelled dataset: MAE per target in physical units, and the paper's scatter plots.

Example::

    pred = TorchPredictor("weights/index/model.pt")
    scores = evaluate(pred, load_dataset("datasets/index/test"))
    scores.mae            # {'z_mm': 0.02, 'alpha_deg': 0.3, ...}
    mae_by_band(scores, "z_mm")   # the same in five bands of depth, shallowest first
    plot_scatter(scores, "outputs/eval/index.png", title="index, standard transfer")
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from microtac_farm.learning.datasets import TactileDataset
from microtac_farm.node.model.labels import output_keys


@dataclass
class Scores:
    keys: tuple[str, ...]
    predictions: np.ndarray  # (N, n) physical units
    targets: np.ndarray
    labels: tuple

    @property
    def mae(self) -> dict[str, float]:
        err = np.abs(self.predictions - self.targets).mean(axis=0)
        return {k: float(e) for k, e in zip(self.keys, err)}


def mae_by_band(scores: Scores, key: str, n_bands: int = 5) -> list[dict]:
    """MAE per target within each of ``n_bands`` equal-count bands of one target's values (e.g.
    ``z_mm``: how the errors change with contact depth), shallowest band first. Each band:
    ``{"low", "high", "n", "mae": {key: MAE}}``.

    >>> s = Scores(("z_mm", "fz_n"), np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 2.0]]),
    ...            np.array([[1.0, 0.0], [2.0, 1.0], [3.0, 0.0], [4.0, 0.0]]), labels=())
    >>> [(b["low"], b["high"], b["mae"]["fz_n"]) for b in mae_by_band(s, "z_mm", 2)]
    [(1.0, 2.0, 0.5), (3.0, 4.0, 1.0)]
    """
    if key not in scores.keys:
        raise ValueError(f"no target {key!r} to band by; the targets are {list(scores.keys)}")
    n = len(scores.targets)
    if not 1 <= n_bands <= n:
        raise ValueError(f"{n_bands} bands of {n} frames: need 1 to {n}")
    values = scores.targets[:, scores.keys.index(key)]
    order = np.argsort(values, kind="stable")
    bands = []
    for part in np.array_split(order, n_bands):
        err = np.abs(scores.predictions[part] - scores.targets[part]).mean(axis=0)
        bands.append({"low": float(values[part].min()), "high": float(values[part].max()),
                      "n": int(len(part)), "mae": {k: float(e) for k, e in zip(scores.keys, err)}})
    return bands


def evaluate(predictor, ds: TactileDataset, batch_size: int = 64) -> Scores:
    """Run ``predictor.predict_batch`` over ``ds`` and pair with its targets."""
    if tuple(s.name for s in predictor.metadata.labels) != tuple(s.name for s in ds.labels):
        raise ValueError(f"the model predicts {[s.name for s in predictor.metadata.labels]} but "
                         f"{ds.root} is labelled {[s.name for s in ds.labels]}")
    preds = np.concatenate([predictor.predict_batch(ds.images[i: i + batch_size])
                            for i in range(0, len(ds), batch_size)])
    return Scores(keys=output_keys(ds.labels), predictions=preds, targets=ds.targets, labels=ds.labels)


def _panels(n: int, panel_height_in: float):
    """A figure of ``n`` panels, three to a row, and its axes in order (the spare ones hidden)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 3
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, panel_height_in * rows), squeeze=False)
    flat = [ax for row in axes for ax in row]
    for ax in flat[n:]:
        ax.axis("off")
    return fig, flat[:n]


def _save(fig, path, title: str) -> Path:
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _unit(spec) -> str:
    return {"n": "N"}.get(spec.unit, spec.unit)


def plot_scatter(scores: Scores, path, title: str = "") -> Path:
    """Predicted against target for each output, with its MAE, as the paper's prediction figure."""
    fig, axes = _panels(len(scores.keys), 3.2)
    for i, (ax, key, spec) in enumerate(zip(axes, scores.keys, scores.labels)):
        t, p = scores.targets[:, i], scores.predictions[:, i]
        ax.scatter(t, p, s=4, alpha=0.5, c=np.abs(p - t), cmap="viridis")
        lo, hi = spec.low, spec.high
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.set_xlabel(f"target {spec.name} ({_unit(spec)})")
        ax.set_ylabel(f"predicted {spec.name} ({_unit(spec)})")
        ax.set_title(f"MAE {scores.mae[key]:.3f} {_unit(spec)}", fontsize=10)
        ax.grid(alpha=0.3)
    return _save(fig, path, title)


def plot_by_band(bands: list[dict], labels: tuple, path, key: str = "z_mm", title: str = "") -> Path:
    """Each target's MAE against the band of ``key`` it was scored in (``mae_by_band``'s bands, with
    ``labels`` the targets' specs in order): a point at the band's middle, a bar across its range."""
    keys = list(bands[0]["mae"])
    band_spec = labels[keys.index(key)]
    mid = np.array([(b["low"] + b["high"]) / 2 for b in bands])
    half = np.array([(b["high"] - b["low"]) / 2 for b in bands])
    fig, axes = _panels(len(keys), 2.8)
    for ax, k, spec in zip(axes, keys, labels):
        ax.errorbar(mid, [b["mae"][k] for b in bands], xerr=half, fmt="o-", ms=4, capsize=2)
        ax.set_xlabel(f"{band_spec.name} ({_unit(band_spec)})")
        ax.set_ylabel(f"MAE {spec.name} ({_unit(spec)})")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    return _save(fig, path, title)
