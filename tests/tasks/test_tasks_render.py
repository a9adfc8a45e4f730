"""Frames show what happened; episodes can be recorded."""

import numpy as np
import pytest
from PIL import Image

from swarm_tasks import TASK_NAMES, make_env, rendering
from swarm_tasks.recording import record_episode

FRAME_PATH = "/tmp/formation_frame.png"


def pixels_of(frame, colour):
    return int(np.count_nonzero(np.all(frame == np.array(colour, np.uint8), axis=-1)))


def push_right(observations):
    return {agent: np.array([1.0, 0.0], np.float32) for agent in observations}


def test_formation_frame_shows_agents_landmark_and_circle():
    env = make_env("formation", 10, render_mode="rgb_array")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    while env.agents:
        env.step({agent: rng.uniform(-1, 1, 2).astype(np.float32) for agent in env.agents})
    frame = env.render()
    Image.fromarray(frame).save(FRAME_PATH)
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    agent_disc_px = np.pi * (0.05 * frame.shape[0] / (2 * env.DEFAULT_HALF_EXTENT)) ** 2
    assert pixels_of(frame, rendering.AGENT) > 3 * agent_disc_px  # several agents, even if some overlap
    assert pixels_of(frame, rendering.LANDMARK) > 0.5 * agent_disc_px
    assert pixels_of(frame, rendering.FORMATION) > 2 * np.pi * 0.7 * frame.shape[0] / 2.6  # ~ the circle's length


@pytest.mark.parametrize("name", TASK_NAMES)
def test_every_task_renders_a_non_blank_frame(name):
    env = make_env(name, 4, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    assert pixels_of(frame, rendering.BACKGROUND) < frame.shape[0] * frame.shape[1]


def test_render_without_rgb_array_mode_draws_nothing():
    env = make_env("formation")
    env.reset(seed=0)
    assert env.render() is None


def test_record_episode_gif_and_png_strip(tmp_path):
    env = make_env("swapping", 4, render_mode="rgb_array")
    gif = record_episode(env, push_right, tmp_path / "episode.gif", seed=0)
    with Image.open(gif) as image:
        assert image.n_frames == 26  # the reset frame and one per step (all differ: agents move)
    strip = record_episode(env, push_right, tmp_path / "episode.png", seed=0, strip_frames=5)
    with Image.open(strip) as image:
        assert image.size == (5 * 400, 400)
    with pytest.raises(ValueError):
        record_episode(make_env("swapping", 4), push_right, tmp_path / "x.gif", seed=0)
