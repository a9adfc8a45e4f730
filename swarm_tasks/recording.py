"""Record one episode of a task as an animated GIF or as a strip of PNG frames."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image
from pettingzoo import ParallelEnv

logger = logging.getLogger(__name__)

PolicyFn = Callable[[dict], dict]


def rollout_frames(env: ParallelEnv, policy_fn: PolicyFn, seed: int | None) -> list[np.ndarray]:
    """Frames of one episode: after reset, then after every step. policy_fn maps obs dict -> action dict."""
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError("record an env built with render_mode='rgb_array'")
    observations, _ = env.reset(seed=seed)
    frames = [env.render()]
    while env.agents:
        observations, *_ = env.step(policy_fn(observations))
        frames.append(env.render())
    return frames


def record_episode(
    env: ParallelEnv,
    policy_fn: PolicyFn,
    path: str | Path,
    seed: int | None = None,
    strip_frames: int = 6,
) -> Path:
    """Write one episode to `path`: an animated GIF for ``.gif``, else a PNG strip of `strip_frames`
    evenly spaced frames side by side. Returns the path written."""
    path = Path(path)
    frames = rollout_frames(env, policy_fn, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        fps = env.metadata.get("render_fps", 10)
        images = [Image.fromarray(frame) for frame in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    else:
        chosen = np.linspace(0, len(frames) - 1, min(strip_frames, len(frames))).round().astype(int)
        Image.fromarray(np.concatenate([frames[i] for i in chosen], axis=1)).save(path)
    logger.info("recorded %d frames to %s", len(frames), path)
    return path
