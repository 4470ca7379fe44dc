"""Folding inference-mode BatchNorm into the convolution before it.

At inference BN is a per-channel affine map, so ``bn(conv(x))`` equals one convolution with
scaled weights and a bias. Folding removes a full pass over every feature map (half the
memory traffic of a depthwise layer) and is exact up to float rounding.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn


@torch.no_grad()
def fold_bn(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> None:
    """Rewrites ``conv`` in place so that ``conv(x) == bn(conv_before(x))`` in eval mode."""
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    bias = bn.bias - bn.running_mean * scale
    if conv.bias is not None:
        bias = bias + conv.bias * scale
    conv.weight.mul_(scale.reshape(-1, 1, 1, 1))
    conv.bias = nn.Parameter(bias.detach().clone(), requires_grad=False)


def fold_all(model: nn.Module, pairs: Iterable[tuple[str, str]]) -> nn.Module:
    """Folds each (conv, bn) pair, named by dotted module path, and replaces the BN by Identity.

    Args:
        model: a network in eval mode; modified in place and returned.
        pairs: module paths, e.g. ("layer1.0.conv1", "layer1.0.bn1").
    """
    if model.training:
        raise ValueError("fold BatchNorm only into a model in eval mode")
    for conv_path, bn_path in pairs:
        conv = model.get_submodule(conv_path)
        bn = model.get_submodule(bn_path)
        if not isinstance(conv, nn.Conv2d) or not isinstance(bn, nn.BatchNorm2d):
            raise TypeError(
                f"cannot fold {bn_path} into {conv_path}: not a Conv2d/BatchNorm2d pair"
            )
        fold_bn(conv, bn)
        parent_path, _, name = bn_path.rpartition(".")
        parent = model.get_submodule(parent_path) if parent_path else model
        setattr(parent, name, nn.Identity())
    return model
