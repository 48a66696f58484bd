"""The pose/force CNN of Appendix A of Ford et al. (after Lepora & Lloyd 2020, "optimal" TacTip).

One tactile image in (``N x 1 x H x W`` float, pixels scaled to [0, 1]; H x W = 135 x 240 by
default), six label-scaled values out (``z, alpha, beta, Fx, Fy, Fz``, each in about [-1, 1]; see
``microtac_farm.node.model.labels`` for the physical units).

Structure (Appendix A): 4 convolutional blocks, each ``Conv2d`` (3x3, stride 1, no padding) ->
``BatchNorm2d`` -> ``MaxPool2d(2)`` -> ``ReLU`` (the order the appendix states); then flatten,
2 dense hidden layers of 512 units with ReLU (and dropout, coefficient 0 in the paper), then a
linear output layer.

The paper lists "480 convolutional kernels" but not how they are split over the 4 layers, so the
number of filters per layer is configurable (``CNNArchitecture.conv_filters``). Two presets:

* ``DEFAULT`` = ``CNNArchitecture()``: 32 filters per layer; small and fast on a sensor node's CPU.
* ``PAPER_480`` = ``CNNArchitecture(conv_filters=(120, 120, 120, 120))``: 480 kernels in total,
  one reading of the paper's table (about 10x the compute of ``DEFAULT``).

Which one a weights file holds is recorded in its metadata (``microtac_farm.node.model.weights``); the
architecture's dataclass and size arithmetic live in ``microtac_farm.node.model.architecture`` (no torch).

Example::

    import torch
    from microtac_farm.node.model.cnn import CNNArchitecture, PoseForceCNN, flattened_size
    arch = CNNArchitecture()
    flattened_size(arch)                    # 2496 = 32 x 6 x 13
    net = PoseForceCNN(arch).eval()
    net(torch.zeros(1, 1, 135, 240)).shape  # torch.Size([1, 6])
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict

import torch
from torch import nn

from microtac_farm.node.model.architecture import (  # noqa: F401  (re-exported: the names users import)
    DEFAULT,
    PAPER_480,
    POOL,
    CNNArchitecture,
    feature_shapes,
    flattened_size,
    parameter_count,
)


class PoseForceCNN(nn.Module):
    """Appendix A's CNN. Input ``N x 1 x H x W`` float in [0, 1]; output ``N x n_outputs``.

    State-dict keys are named for what they are, e.g. ``features.block1.conv.weight``,
    ``features.block1.bn.running_mean``, ``head.dense1.weight``, ``head.output.bias``.

    >>> net = PoseForceCNN(CNNArchitecture(conv_filters=(8, 8), input_shape=(32, 32)))
    >>> net.eval()(torch.zeros(2, 1, 32, 32)).shape
    torch.Size([2, 6])
    """

    def __init__(self, architecture: CNNArchitecture | None = None) -> None:
        super().__init__()
        arch = architecture if architecture is not None else CNNArchitecture()
        if arch.members != 1:
            raise ValueError(f"PoseForceCNN is one net; an architecture of {arch.members} members is a"
                             " PoseForceEnsemble (build_network builds either)")
        self.architecture = arch
        blocks: OrderedDict[str, nn.Module] = OrderedDict()
        c_in = 1
        for i, c_out in enumerate(arch.conv_filters, start=1):
            blocks[f"block{i}"] = nn.Sequential(
                OrderedDict(
                    conv=nn.Conv2d(c_in, c_out, arch.kernel_size, stride=1, padding=0),
                    bn=nn.BatchNorm2d(c_out),
                    pool=nn.MaxPool2d(POOL),
                    relu=nn.ReLU(),
                )
            )
            c_in = c_out
        self.features = nn.Sequential(blocks)
        head: OrderedDict[str, nn.Module] = OrderedDict(flatten=nn.Flatten())
        n_in = flattened_size(arch)
        for i, units in enumerate(arch.dense_units, start=1):
            head[f"dense{i}"] = nn.Linear(n_in, units)
            head[f"relu{i}"] = nn.ReLU()
            # Always present (identity at p=0) so the module layout never depends on dropout.
            head[f"dropout{i}"] = nn.Dropout(arch.dropout)
            n_in = units
        head["output"] = nn.Linear(n_in, arch.n_outputs)
        self.head = nn.Sequential(head)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        expected = (1, *self.architecture.input_shape)
        if x.dim() != 4 or tuple(x.shape[1:]) != expected:
            raise ValueError(
                f"PoseForceCNN input of shape {tuple(x.shape)} does not match "
                f"(N, {', '.join(map(str, expected))}) (batch, channel, height, width)"
            )
        return self.head(self.features(x))


class PoseForceEnsemble(nn.Module):
    """``architecture.members`` nets of the same architecture, trained apart, as one graph whose
    output is the mean of theirs (one ONNX model on a node). State-dict keys are the members' own
    under ``members.<i>.``.

    >>> arch = CNNArchitecture(conv_filters=(8, 8), input_shape=(32, 32), members=2)
    >>> net = build_network(arch).eval()
    >>> net(torch.zeros(2, 1, 32, 32)).shape, sorted(net.state_dict())[0]
    (torch.Size([2, 6]), 'members.0.features.block1.bn.bias')
    """

    def __init__(self, architecture: CNNArchitecture) -> None:
        super().__init__()
        self.architecture = architecture
        single = dataclasses.replace(architecture, members=1)
        self.members = nn.ModuleList(PoseForceCNN(single) for _ in range(architecture.members))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([member(x) for member in self.members]).mean(dim=0)


def build_network(architecture: CNNArchitecture | None = None) -> nn.Module:
    """``PoseForceCNN`` for one member, ``PoseForceEnsemble`` for several."""
    arch = architecture if architecture is not None else CNNArchitecture()
    return PoseForceCNN(arch) if arch.members == 1 else PoseForceEnsemble(arch)
