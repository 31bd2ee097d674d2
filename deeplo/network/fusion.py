"""A trained network's inference form: the same function, fewer operations.

`fold_batch_norms` folds every eval-mode BatchNorm into the convolution before it: the convolution's
weight is scaled by ``gamma / sqrt(var + eps)`` and gains the bias ``beta - mean * scale``, so the
normalisation costs nothing at inference. The outputs are the network's own to float32 rounding
(tested). A network that normalises otherwise (GroupNorm) keeps those layers as they are.
"""

from __future__ import annotations

import copy

from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval


def fold_batch_norms(model: nn.Module) -> nn.Module:
    """A copy of ``model`` (eval mode) in which each BatchNorm2d registered right after a Conv2d is folded into it.

    "Right after" is the order in which a module registers its children: a ``Sequential``'s
    ``conv, norm, relu``, or a block's ``conv1, norm1, conv2, norm2``.
    """
    folded = copy.deepcopy(model).eval()
    for module in folded.modules():
        children = list(module.named_children())
        for (name, child), (next_name, next_child) in zip(children, children[1:], strict=False):
            if isinstance(child, nn.Conv2d) and isinstance(next_child, nn.BatchNorm2d):
                setattr(module, name, fuse_conv_bn_eval(child, next_child))
                setattr(module, next_name, nn.Identity())
    return folded
