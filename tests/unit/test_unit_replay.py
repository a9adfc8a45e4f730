"""The episode-wise replay buffer B_i: storage layout, sampled transitions, uniformity, ring overwrite."""

import numpy as np
import pytest

from agent_node.checkpoint import ReplaySegments
from agent_node.replay import EpisodeReplay

N, D, A = 2, 3, 2


def _episode(tag: int, T: int, terminal: bool = False):
    """Every entry encodes (episode tag, step): obs = 100*tag + t, act = 100*tag + t + 0.5, reward = 10*tag + t."""
    obs = np.empty((T + 1, N, D), np.float32)
    for t in range(T + 1):
        obs[t] = 100 * tag + t
    act = np.stack([np.full((N, A), 100 * tag + t + 0.5, np.float32) for t in range(T)])
    reward = np.array([10 * tag + t for t in range(T)], np.float32)
    cost = -reward
    term = np.zeros(T, bool)
    term[-1] = terminal
    return obs, act, reward, cost, term


def test_layout_stores_each_observation_once():
    buf = EpisodeReplay(capacity=10, episode_length=5, n_agents=N, obs_dim=D, act_dim=A)
    # 10 // 5 = 2 slots of L + 1 = 6 joint observations and L = 5 joint actions
    assert buf.slots == 2
    assert buf.obs.shape == (2, 6, N, D)
    assert buf.act.shape == (2, 5, N, A)
    assert buf.reward.shape == buf.cost.shape == buf.terminated.shape == (2, 5)
    # obs 2*6*2*3*4 = 288, act 2*5*2*2*4 = 160, reward + cost 2*2*5*4 = 80, terminated 10, length 2*8 = 16
    assert buf.nbytes() == 288 + 160 + 80 + 10 + 16
    assert len(buf) == 0


def test_capacity_below_one_episode_keeps_one_slot():
    assert EpisodeReplay(3, 5, N, D, A).slots == 1


def test_sampled_next_obs_is_the_following_step_of_the_same_episode():
    buf = EpisodeReplay(capacity=15, episode_length=5, n_agents=N, obs_dim=D, act_dim=A)
    buf.add_episode(*_episode(1, 5))
    buf.add_episode(*_episode(2, 3, terminal=True))
    assert len(buf) == 8
    batch = buf.sample(500, np.random.default_rng(0))
    obs = batch["obs"][:, 0, 0]
    tag, t = obs // 100, obs % 100
    assert set(np.unique(tag)) == {1, 2}
    np.testing.assert_array_equal(batch["next_obs"][:, 0, 0], obs + 1)
    np.testing.assert_array_equal(batch["act"][:, 0, 0], obs + 0.5)
    np.testing.assert_array_equal(batch["reward"], 10 * tag + t)
    np.testing.assert_array_equal(batch["cost"], -(10 * tag + t))
    # only the last transition of episode 2 (t = 2) is terminal
    np.testing.assert_array_equal(batch["terminated"], (tag == 2) & (t == 2))
    assert t[tag == 1].max() == 4 and t[tag == 2].max() == 2  # never past an episode's own end
    assert batch["obs"].shape == (500, N, D) and batch["act"].shape == (500, N, A)
    assert batch["obs"].dtype == np.float32 and batch["terminated"].dtype == bool


def test_start_transitions_belong_to_each_sampled_transitions_own_episode_and_cost_no_random_numbers():
    buf = EpisodeReplay(capacity=15, episode_length=5, n_agents=N, obs_dim=D, act_dim=A)
    buf.add_episode(*_episode(1, 5))
    buf.add_episode(*_episode(2, 3, terminal=True))
    plain = buf.sample(200, np.random.default_rng(3))
    assert "start_obs" not in plain and "start_act" not in plain
    batch = buf.sample(200, np.random.default_rng(3), starts=True)
    for key, value in plain.items():                       # the same transitions as without starts
        np.testing.assert_array_equal(batch[key], value)
    tag = batch["obs"][:, 0, 0] // 100
    np.testing.assert_array_equal(batch["start_obs"], np.broadcast_to((100 * tag)[:, None, None], (200, N, D)))
    np.testing.assert_array_equal(batch["start_act"], np.broadcast_to((100 * tag + 0.5)[:, None, None], (200, N, A)))
    assert batch["start_obs"].dtype == batch["start_act"].dtype == np.float32


def test_sampling_is_uniform_over_transitions_with_unequal_lengths():
    buf = EpisodeReplay(capacity=15, episode_length=5, n_agents=N, obs_dim=D, act_dim=A)
    for tag, T in ((1, 1), (2, 2), (3, 5)):
        buf.add_episode(*_episode(tag, T))
    n = 16_000
    obs = buf.sample(n, np.random.default_rng(42))["obs"][:, 0, 0].astype(int)
    transitions = [100 * tag + t for tag, T in ((1, 1), (2, 2), (3, 5)) for t in range(T)]
    counts = np.array([(obs == x).sum() for x in transitions])
    assert counts.sum() == n  # nothing else was sampled
    # 8 transitions, expected 2000 each; chi-square with 7 dof: the 99.9 % point is 24.3
    chi2 = ((counts - 2000) ** 2 / 2000).sum()
    assert chi2 < 24.3
    # per episode 1/8, 2/8, 5/8 -> not 1/3 each, as sampling episodes first would give
    np.testing.assert_allclose(counts[[0]].sum() / n, 1 / 8, atol=0.015)
    np.testing.assert_allclose(counts[1:3].sum() / n, 2 / 8, atol=0.015)
    np.testing.assert_allclose(counts[3:].sum() / n, 5 / 8, atol=0.015)


def test_ring_overwrites_the_oldest_episode():
    buf = EpisodeReplay(capacity=10, episode_length=5, n_agents=N, obs_dim=D, act_dim=A)  # 2 slots
    buf.add_episode(*_episode(1, 5))
    buf.add_episode(*_episode(2, 4))
    buf.add_episode(*_episode(3, 2))  # replaces episode 1 in slot 0
    assert buf.episodes_added == 3 and buf.next_slot == 1
    np.testing.assert_array_equal(buf.length, [2, 4])
    assert len(buf) == 6
    obs = buf.sample(2000, np.random.default_rng(3))["obs"][:, 0, 0]
    tag, t = obs // 100, obs % 100
    assert set(np.unique(tag)) == {2, 3}
    # slot 0 still holds episode 1's stale steps 2..4 past the new end, but they are never sampled
    assert set(np.unique(t[tag == 3])) == {0, 1}
    assert set(np.unique(t[tag == 2])) == {0, 1, 2, 3}
    buf.add_episode(*_episode(4, 1))  # replaces episode 2 in slot 1
    assert buf.next_slot == 0 and len(buf) == 3
    tags = buf.sample(300, np.random.default_rng(4))["obs"][:, 0, 0] // 100
    assert set(np.unique(tags)) == {3, 4}


def test_add_episode_errors_and_empty_episode():
    buf = EpisodeReplay(capacity=10, episode_length=5, n_agents=N, obs_dim=D, act_dim=A)
    with pytest.raises(ValueError):
        buf.sample(1, np.random.default_rng(0))
    obs, act, r, c, term = _episode(1, 6)
    with pytest.raises(ValueError):
        buf.add_episode(obs, act, r, c, term)  # 6 > L
    obs, act, r, c, term = _episode(1, 3)
    with pytest.raises(ValueError):
        buf.add_episode(obs[:3], act, r, c, term)  # 3 observations for 3 transitions
    buf.add_episode(obs[:1], act[:0], r[:0], c[:0], term[:0])
    assert len(buf) == 0 and buf.episodes_added == 0 and buf.next_slot == 0


# --- the buffer kept beside an unfinished run's checkpoints (agent_node.checkpoint.ReplaySegments) -----------
def _tags(buf: EpisodeReplay) -> list[int]:
    """The episode tags the buffer holds, oldest first (from obs[0] = 100 * tag)."""
    part = buf.recent(buf.slots)
    return [int(part["obs"][k, 0, 0, 0]) // 100 for k in range(len(part["length"]))]


def _fill(buf, segs, tags, every):
    """Add episodes ``tags`` (lengths 1..5 in turn), writing a segment after every ``every`` of them."""
    ends = []
    for k, tag in enumerate(tags):
        buf.add_episode(*_episode(tag, 1 + tag % 5))
        if (k + 1) % every == 0:
            ends.append(segs.write(buf))
    return ends


def test_segments_give_a_resumed_buffer_exactly_the_episodes_of_one_that_never_stopped(tmp_path):
    buf, segs = EpisodeReplay(50, 5, N, D, A), ReplaySegments(tmp_path / "agent_0.replay")
    assert _fill(buf, segs, range(1, 8), every=3) == [3, 6]        # a checkpoint after episodes 3 and 6
    assert sorted(p.name for p in segs.folder.iterdir()) == ["000000000-000000003.npz", "000000003-000000006.npz"]
    resumed, again = EpisodeReplay(50, 5, N, D, A), ReplaySegments(segs.folder)
    # episode 7 came after the last checkpoint: a resumed agent plays it again, it is not in the files
    assert again.load(resumed, 6) == 6
    assert _tags(resumed) == [1, 2, 3, 4, 5, 6] and len(resumed) == 2 + 3 + 4 + 5 + 1 + 2
    for k in ("obs", "act", "reward", "cost", "terminated", "length"):
        np.testing.assert_array_equal(resumed.recent(6)[k], buf.recent(7)[k][:6])
    # the next checkpoint appends from where the files stop, with the run's own episode count
    resumed.add_episode(*_episode(7, 3))
    assert again.write(resumed) == 7
    assert (segs.folder / "000000006-000000007.npz").exists()


def test_a_segment_written_after_the_last_checkpoint_is_dropped_on_resume(tmp_path):
    buf, segs = EpisodeReplay(50, 5, N, D, A), ReplaySegments(tmp_path / "r")
    _fill(buf, segs, range(1, 7), every=3)                          # files up to 6; say the checkpoint says 3
    resumed = EpisodeReplay(50, 5, N, D, A)
    assert ReplaySegments(segs.folder).load(resumed, 3) == 3
    assert _tags(resumed) == [1, 2, 3]
    assert sorted(p.name for p in segs.folder.iterdir()) == ["000000000-000000003.npz"]


def test_a_full_buffer_keeps_only_the_segments_it_can_still_hold(tmp_path):
    buf, segs = EpisodeReplay(20, 5, N, D, A), ReplaySegments(tmp_path / "r")   # 4 slots
    assert _fill(buf, segs, range(1, 12), every=2) == [2, 4, 6, 8, 10]
    # the buffer holds episodes 7-10 (and 11, not yet written): segments ending at or before 10 - 4 = 6 are gone
    assert sorted(p.name for p in segs.folder.iterdir()) == ["000000006-000000008.npz", "000000008-000000010.npz"]
    resumed = EpisodeReplay(20, 5, N, D, A)
    assert ReplaySegments(segs.folder).load(resumed, 10) == 4
    assert _tags(resumed) == [7, 8, 9, 10]
    segs.remove()
    assert not segs.folder.exists()


def test_more_episodes_between_two_checkpoints_than_the_buffer_holds(tmp_path):
    buf, segs = EpisodeReplay(15, 5, N, D, A), ReplaySegments(tmp_path / "r")   # 3 slots
    assert _fill(buf, segs, range(1, 9), every=8) == [8]
    assert [p.name for p in segs.folder.iterdir()] == ["000000005-000000008.npz"]
    resumed = EpisodeReplay(15, 5, N, D, A)
    assert ReplaySegments(segs.folder).load(resumed, 8) == 3 and _tags(resumed) == [6, 7, 8]
