"""Every algorithm of the paper as a configuration of the same runtime (Table 1, appendices H, J.5, J.6).

``--algo`` picks a row; the launcher decides from it which processes to start (N agent nodes, or one central
learner for the two centrally trained baselines), and each learner reads its switches from here.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AlgoSpec:
    name: str
    safe: bool               # cost critic and λ
    decentralized: bool      # N agent processes with consensus; False: one central learner process
    entropy: bool            # learned temperature α (False: α = 0)
    local_critic: bool = False   # critics on (o_i, a_i) only (DPDAC-ER-L, appendix J.5)
    shaped: bool = False         # reward r_i - w c_i (appendix J.6), no constraint
    shared_actor: bool = True    # central learner only: one actor for all agents (MASAC-Lag) or N (MASAC)
    linear: bool = False         # the theoretical on-policy algorithm of section 3 (discrete actions)
    summary: str = ""

    def table1(self, n_agents: int) -> tuple[int, int, int]:
        """(reward critics, cost critics, actors) over the whole system, as in Table 1."""
        if self.decentralized:
            return n_agents, (n_agents if self.safe else 0), n_agents
        return 1, (1 if self.safe else 0), (1 if self.shared_actor else n_agents)


ALGORITHMS = {a.name: a for a in (
    AlgoSpec("dpdac-er", safe=True, decentralized=True, entropy=True,
             summary="the paper's algorithm: primal-dual, consensus, entropy regularisation"),
    AlgoSpec("dpdac", safe=True, decentralized=True, entropy=False, summary="DPDAC-ER with α = 0"),
    AlgoSpec("dac-er", safe=False, decentralized=True, entropy=True,
             summary="Hu et al. 2024: no cost critic, no λ"),
    AlgoSpec("dac-er-shaped", safe=False, decentralized=True, entropy=True, shaped=True,
             summary="DAC-ER on the shaped reward r_i - w c_i (--shaping-weight w)"),
    AlgoSpec("dpdac-er-local", safe=True, decentralized=True, entropy=True, local_critic=True,
             summary="DPDAC-ER-L: critics on the agent's own (o_i, a_i) only"),
    AlgoSpec("masac-lag", safe=True, decentralized=False, entropy=True, shared_actor=True,
             summary="central learner on team-mean reward and cost, one shared actor"),
    AlgoSpec("masac", safe=False, decentralized=False, entropy=True, shared_actor=False,
             summary="central learner on team-mean reward, N actors"),
    AlgoSpec("dpdac-linear", safe=True, decentralized=True, entropy=False, linear=True,
             summary="section 3: on-policy, linear critics, softmax actors, discrete actions (toy task)"),
)}


def algo(name: str) -> AlgoSpec:
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; choose from {', '.join(ALGORITHMS)}") from None
