"""The paper's four ways to train models for five sensors (its Fig. "transfer training").

- individual: one model per sensor, from scratch on that sensor's data;
- aggregate: one model on all sensors' data together;
- progressive: one model trained on each sensor in turn, inheriting the weights of the last;
- transfer (standard transfer): the aggregate model, fine-tuned on each sensor's data.

``run_strategy`` returns a trained model per sensor (the aggregate and progressive strategies
give every sensor the same model) and the time each took.

Example::

    data = {f: (load_dataset(root / f / "train"), load_dataset(root / f / "val")) for f in fingers}
    models = run_strategy("transfer", data, CNNArchitecture(), TrainConfig(epochs=20))
    models["index"].state, models["index"].seconds
"""

from __future__ import annotations

import copy
import logging
from dataclasses import dataclass, field
from typing import Optional

from microtac_farm.learning.datasets import TactileDataset, concat
from microtac_farm.learning.training import TrainConfig, TrainResult, train
from microtac_farm.node.model.cnn import CNNArchitecture, PoseForceCNN

log = logging.getLogger(__name__)

STRATEGIES = ("individual", "aggregate", "progressive", "transfer")
Data = dict[str, tuple[TactileDataset, TactileDataset]]  # finger -> (train, validation)


@dataclass
class TrainedModel:
    state: dict
    seconds: float  # training time that produced it (shared stages counted once per model)
    finger: Optional[str]  # None for a model trained on several sensors
    history: list = field(default_factory=list)
    stages: list = field(default_factory=list)  # what it was trained on, in order


def _fit(arch: CNNArchitecture, train_ds, val_ds, cfg: TrainConfig, init: Optional[dict],
         label: str, progress: bool) -> TrainResult:
    model = PoseForceCNN(arch)
    if init is not None:
        model.load_state_dict(init)
    return train(model, train_ds, val_ds, cfg, progress=progress, label=label)


def run_strategy(strategy: str, data: Data, arch: CNNArchitecture, cfg: TrainConfig,
                 progress: bool = True, pretrained: Optional[dict] = None,
                 finetune_cfg: Optional[TrainConfig] = None) -> dict[str, TrainedModel]:
    """Train by ``strategy``; ``pretrained`` (a state dict) skips the aggregate stage of transfer."""
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy {strategy!r} is not one of {STRATEGIES}")
    fingers = list(data)
    if strategy == "individual":
        out = {}
        for f in fingers:
            r = _fit(arch, *data[f], cfg, None, f"individual {f}", progress)
            out[f] = TrainedModel(r.best_state, r.seconds, f, r.history, [f])
        return out
    if strategy == "progressive":
        state, seconds, history = None, 0.0, []
        for f in fingers:
            r = _fit(arch, *data[f], cfg, state, f"progressive {f}", progress)
            state, seconds = r.best_state, seconds + r.seconds
            history += [{**h, "stage": f} for h in r.history]
        return {f: TrainedModel(state, seconds, None, history, fingers) for f in fingers}
    # aggregate and transfer share the aggregate stage
    if pretrained is None:
        agg_train = concat([data[f][0] for f in fingers])
        agg_val = concat([data[f][1] for f in fingers])
        r = _fit(arch, agg_train, agg_val, cfg, None, "aggregate", progress)
        agg = TrainedModel(r.best_state, r.seconds, None, r.history, ["+".join(fingers)])
    else:
        agg = TrainedModel(pretrained, 0.0, None, [], ["pretrained"])
    if strategy == "aggregate":
        return {f: agg for f in fingers}
    out = {}
    for f in fingers:
        r = _fit(arch, *data[f], finetune_cfg or cfg, copy.deepcopy(agg.state), f"transfer {f}", progress)
        out[f] = TrainedModel(r.best_state, agg.seconds + r.seconds, f,
                              [{**h, "stage": "aggregate"} for h in agg.history]
                              + [{**h, "stage": f} for h in r.history], agg.stages + [f])
    return out
