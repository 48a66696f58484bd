"""The paper's comparison of its four training strategies (Tables "Average MAEs" and "training time").

For every strategy: train on each sensor's train/val sets, score each sensor's own test set with the
model that sensor would deploy, and report the MAE per target averaged over the sensors, the
improvement over the individual models, and the training time.

Example::

    result = compare(Path("datasets"), ["thumb", "index"], arch, TrainConfig(epochs=10))
    print(format_tables(result))
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from microtac_farm.learning.datasets import TactileDataset, load_dataset
from microtac_farm.learning.evaluate import Scores, evaluate
from microtac_farm.learning.strategies import STRATEGIES, TrainedModel, run_strategy
from microtac_farm.learning.training import TrainConfig
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.model.cnn import CNNArchitecture, PoseForceCNN

#: the paper's standard-transfer MAEs (Table "Average MAEs"), for the summary
PAPER_TRANSFER_MAE = {"z_mm": 0.014, "alpha_deg": 0.245, "beta_deg": 0.245, "fx_n": 0.032,
                      "fy_n": 0.031, "fz_n": 0.080}
#: the paper's training times, hours on an RTX 2060 (Table "training time")
PAPER_TRAINING_HOURS = {"individual": "0.51 per sensor", "aggregate": "0.73",
                        "progressive": "4.22", "transfer": "1.31 per sensor"}


class _StateModel:
    """A trained state as a predictor over in-memory images (no file round trip)."""

    def __init__(self, arch: CNNArchitecture, state: dict, labels, image: ProcessingConfig):
        import torch

        from microtac_farm.node.model.weights import WeightsMetadata

        self.metadata = WeightsMetadata(architecture=arch, image=image, labels=labels)
        self.net = PoseForceCNN(arch)
        self.net.load_state_dict(state)
        self.net.eval()
        self._torch = torch

    def predict_batch(self, images: np.ndarray) -> np.ndarray:
        from microtac_farm.node.model.labels import from_unit_range

        with self._torch.inference_mode():
            x = self._torch.from_numpy(np.ascontiguousarray(images)).unsqueeze(1).float() / 255.0
            return from_unit_range(self.net(x).double().numpy(), self.metadata.labels)


@dataclass
class StrategyResult:
    strategy: str
    models: dict[str, TrainedModel]
    scores: dict[str, Scores]  # sensor -> its test set scored by its model
    seconds: float  # wall time of the whole strategy

    @property
    def mean_mae(self) -> dict[str, float]:
        keys = next(iter(self.scores.values())).keys
        return {k: float(np.mean([s.mae[k] for s in self.scores.values()])) for k in keys}


@dataclass
class Comparison:
    sensors: list[str]
    results: dict[str, StrategyResult] = field(default_factory=dict)
    config: dict = field(default_factory=dict)

    def improvement_over_individual(self) -> dict[str, dict[str, float]]:
        base = self.results["individual"].mean_mae
        return {s: {k: 100.0 * (1 - r.mean_mae[k] / base[k]) for k in base}
                for s, r in self.results.items() if s != "individual"}


def load_sets(root: Path, sensors: list[str], preset: str, image: ProcessingConfig,
              progress: bool = True, limit: Optional[int] = None
              ) -> dict[str, tuple[TactileDataset, TactileDataset, TactileDataset]]:
    """Each sensor's (train, val, test); ``limit`` keeps the first N of each (reduced runs)."""
    return {s: tuple(load_dataset(root / s / part, preset, image, progress=progress, limit=limit)
                     for part in ("train", "val", "test")) for s in sensors}


def compare(root: Path, sensors: list[str], arch: CNNArchitecture, cfg: TrainConfig,
            strategies: tuple[str, ...] = STRATEGIES, preset: str = "microtac",
            image: Optional[ProcessingConfig] = None, finetune_cfg: Optional[TrainConfig] = None,
            progress: bool = True, log=print, limit: Optional[int] = None) -> Comparison:
    image = image or ProcessingConfig(size=(arch.input_shape[1], arch.input_shape[0]))
    sets = load_sets(Path(root), sensors, preset, image, progress, limit)
    data = {s: (tr, va) for s, (tr, va, _te) in sets.items()}
    labels = next(iter(sets.values()))[0].labels
    out = Comparison(sensors=sensors, config={"architecture": arch.to_dict(), "train": cfg.to_dict(),
                                              "finetune": (finetune_cfg or cfg).to_dict(),
                                              "root": str(root), "preset": preset, "limit": limit})
    aggregate_state = None
    for strategy in strategies:
        t0 = time.perf_counter()
        pretrained = aggregate_state if strategy == "transfer" else None
        models = run_strategy(strategy, data, arch, cfg, progress=progress, pretrained=pretrained,
                              finetune_cfg=finetune_cfg)
        if strategy == "transfer" and aggregate_state is not None:
            agg = out.results["aggregate"].models[sensors[0]]
            for m in models.values():  # count the shared aggregate stage in each sensor's time
                m.seconds += agg.seconds
        if strategy == "aggregate":
            aggregate_state = models[sensors[0]].state
        scores = {s: evaluate(_StateModel(arch, models[s].state, labels, image), sets[s][2])
                  for s in sensors}
        out.results[strategy] = StrategyResult(strategy, models, scores, time.perf_counter() - t0)
        log(f"{strategy}: " + ", ".join(f"{k} {v:.3f}" for k, v in out.results[strategy].mean_mae.items())
            + f" ({out.results[strategy].seconds / 60:.1f} min)")
    return out


def training_hours(result: StrategyResult) -> str:
    """Training time as the paper's table reports it: per sensor for per-sensor models."""
    per_model = {id(m.state): m.seconds for m in result.models.values()}
    if len(per_model) == 1:
        return f"{next(iter(per_model.values())) / 3600:.3f}"
    return f"{np.mean([m.seconds for m in result.models.values()]) / 3600:.3f} per sensor"


def format_tables(c: Comparison) -> str:
    """Markdown: average MAE per strategy with the improvement over individual; training time."""
    keys = list(next(iter(c.results.values())).mean_mae)
    imp = c.improvement_over_individual() if "individual" in c.results else {}
    lines = ["| strategy | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
    for s, r in c.results.items():
        cells = []
        for k in keys:
            cell = f"{r.mean_mae[k]:.3f}"
            if s in imp:
                cell += f" ({imp[s][k]:+.0f}%)"
            cells.append(cell)
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    lines.append("| paper, standard transfer | " + " | ".join(
        f"{PAPER_TRANSFER_MAE[k]:.3f}" if k in PAPER_TRANSFER_MAE else "-" for k in keys) + " |")
    lines += ["", "| strategy | training time here (h) | paper, RTX 2060 (h) |", "|---|---|---|"]
    for s, r in c.results.items():
        lines.append(f"| {s} | {training_hours(r)} | {PAPER_TRAINING_HOURS.get(s, '-')} |")
    return "\n".join(lines)


def per_sensor_table(c: Comparison) -> str:
    """MAE of every sensor's test set under every strategy (the paper's per-fingertip figure)."""
    keys = list(next(iter(c.results.values())).mean_mae)
    lines = ["| strategy | sensor | " + " | ".join(keys) + " |", "|---|---|" + "---|" * len(keys)]
    for s, r in c.results.items():
        for sensor, sc in r.scores.items():
            lines.append(f"| {s} | {sensor} | " + " | ".join(f"{sc.mae[k]:.3f}" for k in keys) + " |")
    return "\n".join(lines)
