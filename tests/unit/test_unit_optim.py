"""agent_node/optim.py's Adam against torch.optim.Adam: the same iterates and interchangeable state dicts."""
from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from agent_node.optim import Adam


def _pair(seed=0):
    torch.manual_seed(seed)
    a = [torch.nn.Parameter(torch.randn(4, 3)), torch.nn.Parameter(torch.randn(5))]
    b = [torch.nn.Parameter(p.detach().clone()) for p in a]
    return a, b


def _grads(params, k):
    g = torch.Generator().manual_seed(100 + k)
    for p in params:
        p.grad = torch.randn(p.shape, generator=g) * (1 + k)


def test_same_iterates_as_torch_adam_for_thirty_steps():
    ours_p, torch_p = _pair()
    ours, ref = Adam(ours_p, lr=3e-3, betas=(0.8, 0.99), eps=1e-6), torch.optim.Adam(torch_p, lr=3e-3,
                                                                                  betas=(0.8, 0.99), eps=1e-6)
    for k in range(30):
        _grads(ours_p, k)
        _grads(torch_p, k)
        ours.step()
        ref.step()
        for p, q in zip(ours_p, torch_p):
            torch.testing.assert_close(p, q, rtol=0, atol=1e-7)
    # the first step moves every coordinate by lr * sign(g), as Adam's bias correction makes it
    p = [torch.nn.Parameter(torch.zeros(3))]
    opt = Adam(p, lr=0.01)
    p[0].grad = torch.tensor([2.0, -0.5, 0.0])
    opt.step()
    torch.testing.assert_close(p[0].detach(), torch.tensor([-0.01, 0.01, 0.0]), rtol=0, atol=1e-7)


def test_state_dicts_load_both_ways_and_continue_identically():
    ours_p, torch_p = _pair(1)
    ours, ref = Adam(ours_p, lr=1e-3), torch.optim.Adam(torch_p, lr=1e-3)
    for k in range(5):
        _grads(ours_p, k)
        _grads(torch_p, k)
        ours.step()
        ref.step()
    # a checkpoint written by torch's Adam continues in ours, and ours in torch's
    ours2_p, torch2_p = [torch.nn.Parameter(p.detach().clone()) for p in torch_p], \
        [torch.nn.Parameter(p.detach().clone()) for p in ours_p]
    ours2, ref2 = Adam(ours2_p, lr=1.0), torch.optim.Adam(torch2_p, lr=1.0)
    ours2.load_state_dict(ref.state_dict())
    ref2.load_state_dict(ours.state_dict())
    assert ours2.lr == 1e-3
    for opt, params in ((ours2, ours2_p), (ref2, torch2_p), (ref, torch_p)):
        _grads(params, 9)
        opt.step()
    for p, q, r in zip(ours2_p, torch2_p, torch_p):
        torch.testing.assert_close(p, r, rtol=0, atol=1e-7)
        torch.testing.assert_close(q, r, rtol=0, atol=1e-7)


def test_bad_state_and_settings_are_errors():
    params, _ = _pair()
    opt = Adam(params, lr=1e-3)
    with pytest.raises(ValueError, match="for \\[1\\] parameters"):
        opt.load_state_dict({"state": {}, "param_groups": [{"params": [0], "lr": 1, "betas": (0.9, 0.9), "eps": 1}]})
    bad = Adam(params, lr=1e-3).state_dict()
    bad["state"] = {0: {"step": torch.tensor(1.0), "exp_avg": torch.zeros(2), "exp_avg_sq": torch.zeros(2)}}
    with pytest.raises(ValueError, match="shape \\(2,\\)"):
        opt.load_state_dict(bad)
    assert opt.state == {}                      # a refused state changes nothing
    with pytest.raises(ValueError, match="empty"):
        Adam([], lr=1e-3)
    with pytest.raises(ValueError, match="invalid"):
        Adam(params, lr=-1.0)


def test_a_learner_never_imports_torch_dynamo():
    code = ("import sys, numpy as np\n"
            "from agent_node.config import LearnerConfig\n"
            "from agent_node.learner import Learner\n"
            "cfg = LearnerConfig(hidden=8, batch_size=4, buffer_size=8).resolved('formation')\n"
            "lr = Learner(agent=0, n_agents=2, obs_dim=3, act_dim=2, cfg=cfg, episode_length=25, seed=0)\n"
            "rng = np.random.default_rng(0)\n"
            "b = {'obs': rng.normal(size=(4, 2, 3)).astype(np.float32), 'act': np.zeros((4, 2, 2), np.float32),\n"
            "     'next_obs': rng.normal(size=(4, 2, 3)).astype(np.float32), 'reward': np.zeros(4, np.float32),\n"
            "     'cost': np.zeros(4, np.float32), 'terminated': np.zeros(4, bool)}\n"
            "lr.update(b); lr.act(np.zeros(3, np.float32))\n"
            "print('torch._dynamo' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
