"""Rollout-time forward passes of small torch MLPs in NumPy.

At the learner's batch size (tens of rows) a torch op costs ~10 us of dispatch and a NumPy op
~1, so acting through NumPy takes a fraction of the time of the same torch forward
(``benchmarks/step_costs.py``). The arrays are views of the parameters (``tensor.numpy()``
shares memory), so in-place optimiser steps and ``load_state_dict`` are seen at once; only
CPU float32 parameters qualify. Learning (losses, gradients) stays in torch.
"""

from __future__ import annotations

import numpy as np
import torch as th

Layers = list  # (W^T, b) pairs and activation names, in order


def numpy_layers(net: th.nn.Sequential) -> Layers | None:
    """Views of an MLP of Linear / Tanh / ReLU modules, or None for anything else."""
    layers: Layers = []
    for module in net:
        if isinstance(module, th.nn.Linear):
            layers.append(linear_view(module))
        elif isinstance(module, (th.nn.Tanh, th.nn.ReLU)):
            layers.append(type(module).__name__)
        else:
            return None
    return layers


def linear_view(module: th.nn.Linear) -> tuple[np.ndarray, np.ndarray]:
    return module.weight.detach().numpy().T, module.bias.detach().numpy()


def run_mlp(layers: Layers, x: np.ndarray) -> np.ndarray:
    for layer in layers:
        if layer == "Tanh":
            x = np.tanh(x)
        elif layer == "ReLU":
            x = np.maximum(x, 0.0)
        else:
            x = x @ layer[0] + layer[1]
    return x
