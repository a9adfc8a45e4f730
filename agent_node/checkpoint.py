"""Checkpoints of an agent node: written atomically (tmp, fsync, rename), read back with ``weights_only=True``.

Shared by the node (save, resume) and ``launch/evaluate.py`` (load a learner to play).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch


class CheckpointError(Exception):
    """A checkpoint that cannot be read, or belongs to another learner or algorithm."""


def checkpoint_path(run_dir: Path, name: str) -> Path:
    return Path(run_dir) / "checkpoints" / f"{name}.pt"


def save(path: Path, state: dict) -> None:
    """Write ``state`` (numpy arrays become tensors) so that a reader sees the old file or the new one, whole."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".pt.tmp")
    with open(tmp, "wb") as fh:
        torch.save(to_tensors(state), fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load(path: Path, *, name: str, algo: str) -> dict:
    """The checkpoint of learner ``name`` of algorithm ``algo``; CheckpointError with a one-line reason otherwise."""
    if not path.exists():
        raise CheckpointError(f"missing checkpoint {path} (has the run written one yet?)")
    try:
        state = torch.load(path, weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unreadable file is the same one-line error
        raise CheckpointError(f"cannot read checkpoint {path}: {err}") from None
    if not isinstance(state, dict) or state.get("algo") != algo or state.get("name") != name:
        got = (state.get("name"), state.get("algo")) if isinstance(state, dict) else (None, None)
        raise CheckpointError(f"{path} is the checkpoint of {got[0]} ({got[1]}), expected {name} ({algo})")
    return state


def to_tensors(obj):
    """numpy arrays -> tensors, recursively, so ``torch.load(weights_only=True)`` can read the checkpoint."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, dict):
        return {k: to_tensors(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_tensors(v) for v in obj)
    return obj


def to_arrays(obj):
    """tensors -> numpy arrays, recursively (the linear learner keeps numpy state)."""
    if isinstance(obj, torch.Tensor):
        return obj.numpy()
    if isinstance(obj, dict):
        return {k: to_arrays(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_arrays(v) for v in obj)
    return obj
