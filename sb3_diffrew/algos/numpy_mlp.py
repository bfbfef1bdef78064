"""Rollout-time forward passes of small torch MLPs in NumPy.

At the learner's batch size (tens of rows) a torch op costs ~10 us of dispatch and a NumPy op
~1, so acting through NumPy takes a fraction of the time of the same torch forward
(``benchmarks/step_costs.py``). The arrays are views of the parameters (``tensor.numpy()``
shares memory), so in-place optimiser steps and ``load_state_dict`` are seen at once, or, with
``copy=True`` (MAPPO, refreshed every rollout), C-ordered copies whose row results do not
depend on the other rows of the call; only CPU float32 parameters qualify. Learning (losses,
gradients) stays in torch.
"""

from __future__ import annotations

import numpy as np
import torch as th

Layers = list  # (W^T, b) pairs and activation names, in order


def numpy_layers(net: th.nn.Sequential, copy: bool = False) -> Layers | None:
    """Views of an MLP of Linear / Tanh / ReLU modules, or None for anything else; ``copy``:
    C-ordered copies of the weights instead (see :func:`linear_view`)."""
    layers: Layers = []
    for module in net:
        if isinstance(module, th.nn.Linear):
            layers.append(linear_view(module, copy))
        elif isinstance(module, (th.nn.Tanh, th.nn.ReLU)):
            layers.append(type(module).__name__)
        else:
            return None
    return layers


def linear_view(module: th.nn.Linear, copy: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(W^T, b) of ``module``: views, or with ``copy`` a C-ordered copy of W^T. OpenBLAS's
    product with the transposed view rounds a row differently depending on how many rows
    the input has (measured, NumPy 2.4); with the C-ordered copy each row's result is the same
    whatever rows it comes with, so acting for a group of copies gives the whole step's
    values. Copies do not follow optimiser steps: refresh them after each update."""
    weight_t = module.weight.detach().numpy().T
    return (np.ascontiguousarray(weight_t) if copy else weight_t), module.bias.detach().numpy()


def run_mlp(layers: Layers, x: np.ndarray) -> np.ndarray:
    for layer in layers:
        if layer == "Tanh":
            x = np.tanh(x)
        elif layer == "ReLU":
            x = np.maximum(x, 0.0)
        else:
            x = x @ layer[0] + layer[1]
    return x
