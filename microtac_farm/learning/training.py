"""Training the pose/force CNN as in the paper's Appendix A.

Adam (betas 0.9, 0.999) with the Keras-style time decay the lab's code used (``decay = 1e-6``:
lr_t = lr_0 / (1 + decay t), t counting batches), MSE on labels scaled to [-1, 1], batch 16; on top of
that the learning rate is reduced when the validation loss plateaus, training stops early when it
stops improving, and the best epoch's weights are kept. Seeded; CPU or CUDA.

Example::

    result = train(PoseForceCNN(arch), train_ds, val_ds, TrainConfig(epochs=20))
    model.load_state_dict(result.best_state)
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from microtac_farm.learning.datasets import TactileDataset

log = logging.getLogger(__name__)


LOSSES = ("mse", "l1", "huber")


def loss_fn(name: str, huber_delta: float = 0.05, reduction: str = "mean"):
    """The training loss ``name`` (one of ``LOSSES``) as ``f(output, target)``."""
    if name == "mse":
        return lambda out, y: nn.functional.mse_loss(out, y, reduction=reduction)
    if name == "l1":
        return lambda out, y: nn.functional.l1_loss(out, y, reduction=reduction)
    if name == "huber":
        return lambda out, y: nn.functional.huber_loss(out, y, reduction=reduction, delta=huber_delta)
    raise ValueError(f"loss must be one of {LOSSES}, got {name!r}")


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    batch_size: int = 16
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    decay: float = 1e-6  # Keras-style per-batch learning-rate decay, as the paper's Adam "decay"
    plateau_factor: float = 0.5
    plateau_patience: int = 3
    early_stop_patience: int = 6
    augment_shift_px: int = 3
    augment_noise_std: float = 0.0  # grey levels of fresh white noise on each draw (torch_data)
    # threshold and lighting drift: each draw's pixels (in [0, 1]) raised to a gamma drawn
    # log-uniform in [exp(-a), exp(a)], a = augment_gamma (torch_data.random_gamma); 0: off
    augment_gamma: float = 0.0
    # the training loss on the label-scaled targets: "mse" (the paper's), "l1" (the MAE the models
    # are judged by; robust to labels made noisy by slip) or "huber" (quadratic below huber_delta)
    loss: str = "mse"
    huber_delta: float = 0.05
    # consistency: the squared difference of the outputs on two fresh noise draws of each image
    # (``consistency_noise_std`` grey levels), times this weight, added to the loss
    consistency_weight: float = 0.0
    consistency_noise_std: float = 1.0
    seed: int = 0
    device: str = "cpu"
    threads: Optional[int] = None  # torch CPU threads (None: torch's default)
    # the model's activations in channels-last (NHWC) memory order: oneDNN's own layout on a CPU,
    # which spares it a reorder around every convolution and pooling; the weights saved are the same
    channels_last: bool = True

    def __post_init__(self) -> None:
        problems = []
        for name in ("epochs", "batch_size", "plateau_patience", "early_stop_patience"):
            if int(getattr(self, name)) < 1:
                problems.append(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("lr", "decay", "augment_shift_px", "augment_noise_std", "consistency_weight",
                     "augment_gamma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                problems.append(f"{name} must be a finite number >= 0, got {value!r}")
        if self.loss not in LOSSES:
            problems.append(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.loss == "huber" and not (math.isfinite(self.huber_delta) and self.huber_delta > 0):
            problems.append(f"huber_delta must be a finite number > 0, got {self.huber_delta!r}")
        if not 0 < self.plateau_factor <= 1:
            problems.append(f"plateau_factor must be in (0, 1], got {self.plateau_factor!r}")
        if self.consistency_weight > 0 and not (math.isfinite(self.consistency_noise_std)
                                                and self.consistency_noise_std > 0):
            problems.append("consistency_noise_std must be > 0 grey levels when consistency_weight is"
                            f" set (two equal draws would agree by construction), got"
                            f" {self.consistency_noise_std!r}")
        if problems:
            raise ValueError("training config: " + "; ".join(problems))

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class TrainResult:
    best_state: dict
    best_epoch: int
    best_val_loss: float
    history: list = field(default_factory=list)
    seconds: float = 0.0
    stopped_early: bool = False
    interrupted: bool = False


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during ``train``: ``result`` holds the best finished epoch (``best_epoch`` -1: none
    finished), ``label`` the stage it interrupted."""

    def __init__(self, result: TrainResult, label: str):
        super().__init__(label)
        self.result, self.label = result, label


def resolve_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda asked for, but torch sees no CUDA GPU (a CPU build of torch,"
                           " or no driver); install a CUDA build of torch (README) or use --device cpu")
    return torch.device(name)


def evaluate_loss(model: nn.Module, ds: TactileDataset, device: torch.device, batch_size: int = 64,
                  loss: str = "mse", huber_delta: float = 0.05) -> float:
    """The mean of ``loss`` over every output of ``ds`` (label-scaled)."""
    f = loss_fn(loss, huber_delta, reduction="sum")
    model.eval()
    loader = DataLoader(ds.torch(0), batch_size=batch_size, shuffle=False)
    total, n = 0.0, 0
    with torch.inference_mode():
        for x, y in loader:
            out = model(x.to(device))
            total += float(f(out, y.to(device)))
            n += y.numel()
    return total / max(n, 1)


def _saved_state(model: nn.Module) -> dict:
    """A copy of the weights on the CPU in the standard (contiguous) layout, whatever the training's."""
    return {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}


def model_scores(model: nn.Module, ds: TactileDataset, device: str = "cpu", batch_size: int = 64):
    """``Scores`` (MAE per target in physical units) of an in-memory model on ``ds``."""
    from microtac_farm.learning.evaluate import Scores
    from microtac_farm.node.model.labels import from_unit_range, output_keys

    dev = resolve_device(device)
    model.to(dev).eval()
    outs = []
    with torch.inference_mode():
        for i in range(0, len(ds), batch_size):
            x = torch.from_numpy(np.ascontiguousarray(ds.images[i: i + batch_size])).to(dev)
            x = x.unsqueeze(1) if x.dim() == 3 else x  # frames (N, H, W), or images of channels
            outs.append(model(x.float().div_(255.0)).to("cpu", torch.float64).numpy())
    preds = from_unit_range(np.concatenate(outs), ds.labels)
    return Scores(keys=output_keys(ds.labels), predictions=preds, targets=ds.targets, labels=ds.labels)


def train(model: nn.Module, train_ds: TactileDataset, val_ds: TactileDataset, cfg: TrainConfig,
          progress: bool = True, label: str = "",
          monitor: Optional[dict[str, TactileDataset]] = None) -> TrainResult:
    """Train ``model`` in place from its current weights; returns the best epoch's state.

    ``val_ds`` chooses the best epoch and drives the plateau and early stop; each of ``monitor``'s
    sets is scored every epoch too (``<name>_loss`` in the history), chosen by nothing."""
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    layout = torch.channels_last if cfg.channels_last else torch.contiguous_format
    model.to(device, memory_format=layout)
    generator = torch.Generator().manual_seed(cfg.seed)
    loader = DataLoader(train_ds.torch(cfg.augment_shift_px, cfg.seed, cfg.augment_noise_std,
                                       cfg.augment_gamma),
                        batch_size=cfg.batch_size, shuffle=True, generator=generator, drop_last=False)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=cfg.betas)
    plateau = [1.0]  # reduced on plateau; multiplies the time-decayed rate
    decay = torch.optim.lr_scheduler.LambdaLR(opt, lambda t: plateau[0] / (1.0 + cfg.decay * t))
    best = TrainResult(best_state=_saved_state(model), best_epoch=-1, best_val_loss=float("inf"))
    t_start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        # batches, not epochs: a long epoch shows its progress and the ETA of the whole stage
        bar = tqdm(total=cfg.epochs * len(loader), desc=f"train {label}".strip(), unit="batch", leave=False,
                   dynamic_ncols=True)
    try:
        _epochs(model, loader, val_ds, cfg, opt, decay, plateau, best, device, bar, label, layout, monitor)
    except KeyboardInterrupt as exc:
        best.interrupted = True
        best.seconds = time.perf_counter() - t_start
        if bar is not None:
            bar.close()
        raise TrainingInterrupted(best, label) from exc
    if bar is not None:
        bar.close()
    best.seconds = time.perf_counter() - t_start
    return best


def _epochs(model, loader, val_ds, cfg: TrainConfig, opt, decay, plateau, best: TrainResult, device,
            bar, label: str, layout, monitor: Optional[dict]) -> None:
    since_best, since_reduce = 0, 0
    fit = loss_fn(cfg.loss, cfg.huber_delta)
    for epoch in range(cfg.epochs):
        model.train()
        t0 = time.perf_counter()
        total, total_consistency, n = 0.0, 0.0, 0
        if bar is not None:
            bar.set_description(f"train {label} epoch {epoch + 1}/{cfg.epochs}".replace("  ", " "))
        for x, y in loader:
            x, y = x.to(device, memory_format=layout), y.to(device)
            opt.zero_grad(set_to_none=True)
            if cfg.consistency_weight > 0:
                sd = cfg.consistency_noise_std / 255.0
                pair = torch.cat([x + sd * torch.randn_like(x), x + sd * torch.randn_like(x)])
                out_a, out_b = model(pair).chunk(2)
                supervised = fit(out_a, y)
                consistency = nn.functional.mse_loss(out_a, out_b)
                loss = supervised + cfg.consistency_weight * consistency
                total_consistency += float(consistency.detach()) * len(y)
            else:
                loss = supervised = fit(model(x), y)
            loss.backward()
            opt.step()
            decay.step()
            total += float(supervised.detach()) * len(y)  # the val loss's measure, to compare with it
            n += len(y)
            if bar is not None:
                bar.update(1)
        train_s = time.perf_counter() - t0
        val = evaluate_loss(model, val_ds, device, loss=cfg.loss, huber_delta=cfg.huber_delta)
        lr_now = opt.param_groups[0]["lr"]
        best.history.append({"epoch": epoch, "train_loss": total / max(n, 1), "val_loss": val,
                             "lr": lr_now, "seconds": time.perf_counter() - t0,
                             "train_images_per_s": n / max(train_s, 1e-9)})
        for name, ds in (monitor or {}).items():
            best.history[-1][f"{name}_loss"] = evaluate_loss(model, ds, device, loss=cfg.loss,
                                                             huber_delta=cfg.huber_delta)
        if cfg.consistency_weight > 0:  # the unweighted mean squared disagreement of the two draws
            best.history[-1]["train_consistency"] = total_consistency / max(n, 1)
        if val < best.best_val_loss - 1e-7:
            best.best_val_loss, best.best_epoch = val, epoch
            best.best_state = _saved_state(model)
            since_best = since_reduce = 0
        else:
            since_best += 1
            since_reduce += 1
        if since_reduce >= cfg.plateau_patience:  # reduce on plateau, on top of the time decay
            plateau[0] *= cfg.plateau_factor
            since_reduce = 0
            log.info("%s: validation loss flat for %d epochs, learning rate x%.2f", label,
                     cfg.plateau_patience, cfg.plateau_factor)
        if bar is not None:
            bar.set_postfix(train=f"{total / max(n, 1):.4f}", val=f"{val:.4f}", best=best.best_epoch + 1,
                            img_s=f"{n / max(train_s, 1e-9):.0f}")
        if since_best >= cfg.early_stop_patience:
            best.stopped_early = True
            if bar is not None:
                bar.update(bar.total - bar.n)
            break
