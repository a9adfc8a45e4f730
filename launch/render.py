"""Record one episode of a trained run to a GIF (the paper's Figure 4 shows such episodes' last frames).

    python -m launch.render RUN_DIR --out RUN_DIR/episode.gif [--seed K] [--last-frame end.png]

The policies are the run's checkpoints, rebuilt in this process and acting deterministically, exactly as
``launch/evaluate.py`` does (``TeamPolicy``); the task is drawn with its ``render_mode="rgb_array"``
(``swarm_tasks.recording``). ``--seed K`` picks evaluation episode K's start (the seeds evaluate.py plays).
An output ending in .png is a strip of six frames instead of a GIF. A missing checkpoint is a one-line error
and exit status 2.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from launch.evaluate import EvalError, TeamPolicy, episode_seed


def render_run(run_dir: Path, out: Path, seed_index: int = 0, last_frame: Path | None = None) -> dict:
    """Record episode ``seed_index`` of the evaluation seeds; returns what was written."""
    from PIL import Image
    from swarm_tasks.recording import rollout_frames

    policy = TeamPolicy(run_dir, render_mode="rgb_array")
    seed = episode_seed(policy.run.seed, seed_index)
    frames = rollout_frames(policy.env, policy, seed)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".gif":
        fps = policy.env.metadata.get("render_fps", 10)
        images = [Image.fromarray(f) for f in frames]
        images[0].save(out, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    else:
        chosen = np.linspace(0, len(frames) - 1, min(6, len(frames))).round().astype(int)
        Image.fromarray(np.concatenate([frames[i] for i in chosen], axis=1)).save(out)
    if last_frame is not None:
        Path(last_frame).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(frames[-1]).save(last_frame)
    changed = sum(int(np.any(a != b)) for a, b in zip(frames, frames[1:]))
    return {"out": out, "frames": len(frames), "frames_changed": changed, "seed": seed, "last_frame": last_frame,
            "task": policy.run.task, "algo": policy.spec.name}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="render", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    parser.add_argument("--out", type=Path, default=None, help="GIF (or PNG strip) to write (default RUN_DIR/episode.gif)")
    parser.add_argument("--seed", type=int, default=0, metavar="K", help="which evaluation episode's start (default 0)")
    parser.add_argument("--last-frame", type=Path, default=None, metavar="PNG", help="also save the last frame")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    out = args.out or args.run_dir / "episode.gif"
    try:
        info = render_run(args.run_dir, out, args.seed, args.last_frame)
    except EvalError as err:
        print(f"render: error: {err}", file=sys.stderr)
        return 2
    print(f"{info['algo']} on {info['task']}: {info['frames']} frames ({info['frames_changed']} changed from the "
          f"one before) -> {info['out']}" + (f"; last frame -> {info['last_frame']}" if info["last_frame"] else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
