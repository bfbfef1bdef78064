"""Model files that load without unpickling anything.

SB3's ``.zip`` keeps the model's attributes cloudpickled in its ``data`` entry, so opening a
run folder someone else made would run any code they put there. Every algorithm here saves
one ``.safetensors`` file instead: the network weights and optimiser tensors as plain tensors,
and in the file's string metadata (JSON) the optimiser's parameter groups and the counters
(time steps, updates, exploration). Loading rebuilds the model from the run's
``config.yaml`` (read with ``yaml.safe_load``) and the VecEnv it will drive, then fills in
the tensors. Replay buffers are ``.npz`` files read with ``allow_pickle=False``.

A legacy ``.zip`` (made before this format) is refused with a message, never opened.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import torch as th
from safetensors import safe_open
from safetensors.torch import load_file, save

from .common.safe_files import write_inside

FORMAT = "sb3-diffrew-model-v1"
MODEL_SUFFIX = ".safetensors"
REPLAY_FILE = "replay_buffer.npz"
# Counters of SB3's algorithms that decide how training goes on after a resume.
SB3_COUNTERS = ("num_timesteps", "_n_updates", "_episode_num", "_n_calls", "exploration_rate")


class UnsafeOrUnreadableModel(ValueError):
    """A model file that is not ours, is damaged, or would need pickle to load."""


def atomic_save_file(tensors: dict[str, th.Tensor], path: Path, metadata: dict[str, str]) -> None:
    """A safetensors file written inside its folder at that moment (``write_inside``: a new
    file renamed over the name, never through a link; a kill never leaves half a file)."""
    path = Path(path)
    write_inside(path.parent, path.name, save(tensors, metadata=metadata))


def optimizer_tensors(optimizer: th.optim.Optimizer, prefix: str) -> tuple[dict[str, th.Tensor], str]:
    """An optimiser's state as flat tensors plus its parameter groups as JSON."""
    state = optimizer.state_dict()
    tensors = {}
    for pid, pstate in state["state"].items():
        for key, value in pstate.items():
            value = th.as_tensor(value).detach().cpu()
            tensors[f"{prefix}.{pid}.{key}"] = value.reshape(-1) if value.dim() == 0 else value.contiguous()
    return tensors, json.dumps(state["param_groups"])


def load_optimizer(optimizer: th.optim.Optimizer, tensors: dict[str, th.Tensor], prefix: str,
                   groups_json: str) -> None:
    state: dict[int, dict[str, th.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith(prefix + "."):
            pid, name = key[len(prefix) + 1:].split(".", 1)
            state.setdefault(int(pid), {})[name] = value.reshape(()) if name == "step" else value
    optimizer.load_state_dict({"state": state, "param_groups": json.loads(groups_json)})


def read_metadata(path: Path) -> dict[str, str]:
    path = Path(path)
    if path.suffix == ".zip":
        raise UnsafeOrUnreadableModel(
            f"{path} is an SB3 .zip (the format before sb3-diffrew-model-v1): loading it would "
            "unpickle code from the file, so it is refused; retrain, or convert it yourself if "
            "you trust its origin")
    try:
        with safe_open(str(path), framework="pt") as fh:
            return dict(fh.metadata() or {})
    except Exception as err:  # noqa: BLE001 - a damaged file of any kind reads the same
        raise UnsafeOrUnreadableModel(f"{path} is not a readable model file: {err}") from err


def save_model(model, path: Path) -> None:
    """Any of the three algorithms (MAPPO, MADQN, QMIX, all SB3 algorithms) as one safetensors
    file: the policy's tensors (QMIX's holds the agent, the mixer and their targets), the
    optimiser and the counters."""
    algo = getattr(type(model), "file_algo", None)  # each algorithm class names its file format
    if algo is None:
        raise TypeError(f"{type(model).__name__} is not one of this toolkit's algorithms (no file_algo)")
    tensors = {f"policy.{k}": v.detach().cpu().contiguous() for k, v in model.policy.state_dict().items()}
    optim, groups = optimizer_tensors(model.policy.optimizer, "optim")
    tensors.update(optim)
    counters = {name: getattr(model, name) for name in SB3_COUNTERS if hasattr(model, name)}
    meta = {"format": FORMAT, "algo": algo, "optim_groups": groups,
            "counters": json.dumps({k: float(v) if isinstance(v, float) else int(v)
                                    for k, v in counters.items()}),
            "obs_dim": str(int(model.observation_space.shape[0]))}
    atomic_save_file(tensors, path, meta)


def check_metadata(meta: dict[str, str], path: Path, algo: str) -> None:
    if meta.get("format") != FORMAT or meta.get("algo") != algo:
        raise UnsafeOrUnreadableModel(
            f"{path} is not an sb3-diffrew {algo} model (format {meta.get('format')!r}, "
            f"algo {meta.get('algo')!r})")


def load_model(model, path: Path, meta: dict[str, str]) -> None:
    """Fill a freshly built ``model`` with the weights, optimiser and counters at ``path``
    (``meta``: its checked metadata, :func:`read_metadata` and :func:`check_metadata`)."""
    obs_dim = int(meta["obs_dim"])
    if (obs_dim,) != tuple(model.observation_space.shape):
        raise UnsafeOrUnreadableModel(
            f"{path} was trained for observations of shape ({obs_dim},), but this env "
            f"configuration gives {tuple(model.observation_space.shape)}: check max_neighbours, "
            "n_seats and the env settings")
    tensors = load_file(str(path), device=str(model.device))
    policy = {k[len("policy."):]: v for k, v in tensors.items() if k.startswith("policy.")}
    try:
        model.policy.load_state_dict(policy)
    except RuntimeError as err:
        raise UnsafeOrUnreadableModel(
            f"{path}: the weights do not fit the network (trained with other n_seats or "
            f"hyperparameters?): {err}") from err
    load_optimizer(model.policy.optimizer, tensors, "optim", meta["optim_groups"])
    for name, value in read_counters(meta, path).items():
        setattr(model, name, value)


def read_counters(meta: dict[str, str], path: Path) -> dict[str, int | float]:
    """SB3's counters from the metadata: only the known names, numbers >= 0 (a file must not
    set arbitrary attributes of the model)."""
    try:
        counters = json.loads(meta["counters"])
    except (KeyError, ValueError) as err:
        raise UnsafeOrUnreadableModel(f"{path}: unreadable counters in its metadata ({err})") from err
    if not isinstance(counters, dict) or set(counters) - set(SB3_COUNTERS):
        raise UnsafeOrUnreadableModel(f"{path}: its metadata sets {sorted(counters)}; only "
                                      f"{list(SB3_COUNTERS)} are counters")
    for name, value in counters.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < float("inf"):
            raise UnsafeOrUnreadableModel(f"{path}: counter {name}={value!r} must be a number >= 0")
    return counters


def save_replay(buffer, path: Path) -> None:
    """A replay buffer (MADQN's transitions, QMIX's episodes) as ``.npz`` arrays of its
    ``state_dict()`` (no pickle), written as :func:`atomic_save_file` writes."""
    data = io.BytesIO()
    np.savez(data, **buffer.state_dict())
    write_inside(Path(path).parent, Path(path).name, data.getvalue())


def compressed_replay(path: Path) -> bytes:
    """The replay buffer file at ``path`` re-encoded with deflate (``np.savez_compressed``): the
    same arrays, which :func:`load_replay` reads alike, at a twentieth of QMIX's padded episodes."""
    with np.load(Path(path), allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    out = io.BytesIO()
    np.savez_compressed(out, **arrays)
    return out.getvalue()


def load_replay(buffer, path: Path) -> None:
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            state = {name: data[name] for name in data.files}
        for name, array in state.items():  # a NaN reward would poison every update it is sampled in
            if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
                raise ValueError(f"{name} holds non-finite values")
        buffer.load_state_dict(state)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise UnsafeOrUnreadableModel(f"{path} is not a readable replay buffer: {err}") from err
