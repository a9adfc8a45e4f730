"""Checkpoints of an agent node: written atomically (tmp, fsync, rename), read back with ``weights_only=True``.

Shared by the node (save, resume) and ``launch/evaluate.py`` (load a learner to play).

While a run is unfinished, its replay buffer is kept whole beside the checkpoint (``ReplaySegments``): each
checkpoint appends the episodes added since the previous one as a segment file, so a resumed agent samples from
the same buffer as one that never stopped, and a checkpoint writes ~1 MB per 50 episodes at N = 10 instead of
the whole buffer. A finished run's checkpoint keeps only the latest episodes, inside the checkpoint file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from swarm_proto.config import write_atomic


class CheckpointError(Exception):
    """A checkpoint that cannot be read, or belongs to another learner or algorithm."""


def checkpoint_path(run_dir: Path, name: str) -> Path:
    return Path(run_dir) / "checkpoints" / f"{name}.pt"


def save(path: Path, state: dict) -> None:
    """Write ``state`` (numpy arrays become tensors) so that a reader sees the old file or the new one, whole."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, lambda fh: torch.save(to_tensors(state), fh))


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


class ReplaySegments:
    """Segment files ``<start>-<end>.npz`` in one folder, each holding the episodes ``start..end-1`` of one agent's
    buffer (``EpisodeReplay.episodes_added`` counts them). ``write`` appends what came since the last write;
    ``load`` refills a fresh buffer from the segments that a checkpoint says were in it (``end``), keeping the
    latest episodes the buffer has room for, and removes segments written after that checkpoint (an agent killed
    between the two writes)."""

    FIELDS = ("obs", "act", "reward", "cost", "terminated", "length")

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.saved = 0        # episodes of the buffer already in segment files
        self.base = 0         # the run's episode count of the buffer before its first episode (set by load)

    def _segments(self) -> list[tuple[int, int, Path]]:
        out = []
        for p in self.folder.glob("*.npz"):
            a, _, b = p.stem.partition("-")
            if a.isdigit() and b.isdigit():
                out.append((int(a), int(b), p))
        return sorted(out)

    def write(self, replay) -> int:
        """Append the episodes added since the last write; the buffer's episode count, which the checkpoint
        records. Segments wholly older than what the buffer still holds are removed."""
        end = self.base + replay.episodes_added
        new = min(end - self.saved, replay.episodes_added, replay.slots)
        if new > 0:
            self.folder.mkdir(parents=True, exist_ok=True)
            part = replay.recent(new)
            write_atomic(self.folder / f"{end - new:09d}-{end:09d}.npz", lambda fh: np.savez(fh, **part))
        self.saved = end
        for a, b, p in self._segments():
            if b <= end - replay.slots:
                p.unlink()
        return end

    def load(self, replay, end: int) -> int:
        """Refill ``replay`` (empty) with episodes ``end - slots .. end-1`` from the segments; how many came
        (fewer than min(end, slots) only if segment files were removed by hand)."""
        first = max(0, end - replay.slots)
        loaded = 0
        for a, b, p in self._segments():
            if b > end:
                p.unlink()
                continue
            if b <= first:
                continue
            with np.load(p) as z:
                part = {k: z[k][max(0, first - a):] for k in self.FIELDS}
            replay.add_recent(part)
            loaded += len(part["length"])
        self.base, self.saved = end - replay.episodes_added, end
        return loaded

    def remove(self) -> None:
        for _, _, p in self._segments():
            p.unlink()
        for p in self.folder.glob("*.tmp"):
            p.unlink()
        if self.folder.is_dir() and not any(self.folder.iterdir()):
            self.folder.rmdir()
        self.saved = self.base = 0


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
