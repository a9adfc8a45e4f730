"""Adam, written out: the same arithmetic as ``torch.optim.Adam`` (its single-tensor path, the default for
CPU tensors) and the same ``state_dict`` layout, so checkpoints load in either direction.

Why not ``torch.optim.Adam``: constructing any torch optimizer imports ``torch._dynamo`` (through
``torch._compile._disable_dynamo`` in ``add_param_group``). In an agent process that costs about 1 s of CPU
at start-up and ~70 MB of resident memory, paid again by every restarted agent, for a compiler we never use.

Only what the learners use is here: lr, betas, eps; no weight decay, amsgrad or maximize.
"""
from __future__ import annotations

import math
from collections.abc import Iterable

import torch


class Adam:
    def __init__(self, params: Iterable[torch.Tensor], lr: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8):
        self.params = list(params)
        if not self.params:
            raise ValueError("Adam got an empty parameter list")
        if not lr >= 0.0 or not 0.0 <= betas[0] < 1.0 or not 0.0 <= betas[1] < 1.0 or not eps >= 0.0:
            raise ValueError(f"invalid Adam settings lr={lr}, betas={betas}, eps={eps}")
        self.lr, self.betas, self.eps = float(lr), (float(betas[0]), float(betas[1])), float(eps)
        self.state: dict[int, dict[str, torch.Tensor]] = {}

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        beta1, beta2 = self.betas
        for i, p in enumerate(self.params):
            if p.grad is None:
                continue
            grad = p.grad
            st = self.state.get(i)
            if st is None:
                st = self.state[i] = {"step": torch.tensor(0.0), "exp_avg": torch.zeros_like(p),
                                      "exp_avg_sq": torch.zeros_like(p)}
            st["step"] += 1
            step = float(st["step"])
            st["exp_avg"].lerp_(grad, 1 - beta1)
            st["exp_avg_sq"].mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            step_size = self.lr / (1 - beta1 ** step)
            denom = (st["exp_avg_sq"].sqrt() / math.sqrt(1 - beta2 ** step)).add_(self.eps)
            p.addcdiv_(st["exp_avg"], denom, value=-step_size)

    # --- checkpoints: torch.optim.Adam's layout -------------------------------------------------------------
    def state_dict(self) -> dict:
        group = {"lr": self.lr, "betas": self.betas, "eps": self.eps, "weight_decay": 0, "amsgrad": False,
                 "maximize": False, "foreach": None, "capturable": False, "differentiable": False, "fused": None,
                 "decoupled_weight_decay": False, "params": list(range(len(self.params)))}
        state = {i: {k: v.clone() for k, v in st.items()} for i, st in self.state.items()}
        return {"state": state, "param_groups": [group]}

    def load_state_dict(self, state_dict: dict) -> None:
        groups = state_dict["param_groups"]
        if len(groups) != 1 or len(groups[0]["params"]) != len(self.params):
            raise ValueError(f"optimizer state for {[len(g['params']) for g in groups]} parameters, this Adam has "
                             f"{len(self.params)}")
        index = {pid: i for i, pid in enumerate(groups[0]["params"])}
        state = {}
        for pid, st in state_dict["state"].items():
            i = index[pid]
            if st["exp_avg"].shape != self.params[i].shape or st["exp_avg_sq"].shape != self.params[i].shape:
                raise ValueError(f"optimizer state of parameter {i} has shape {tuple(st['exp_avg'].shape)}, "
                                 f"the parameter {tuple(self.params[i].shape)}")
            state[i] = {"step": torch.as_tensor(st["step"], dtype=torch.float32).clone(),
                        "exp_avg": st["exp_avg"].detach().clone().to(self.params[i].dtype),
                        "exp_avg_sq": st["exp_avg_sq"].detach().clone().to(self.params[i].dtype)}
        g = groups[0]
        self.lr, self.betas, self.eps = float(g["lr"]), (float(g["betas"][0]), float(g["betas"][1])), float(g["eps"])
        self.state = state
