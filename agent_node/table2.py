"""The paper's Table 2, one column per task, in the paper's names, with the setup of section 5 and appendix J.2.

This is the project's one copy of those numbers. The learner's defaults (``agent_node.config.LearnerConfig``)
and the experiment configs (``launch.experiment_config.load_config``) both read it; editable JSON copies for
``run_experiment --config-dir`` come from ``python -m launch.experiment_config --write DIR``.

    config("formation")            -> {"task": "formation", "source": ..., "M": 20000, ..., "b_bar": 2.0, ...}
    per_task("toy")                -> Formation's (b̄, l_π, l_λ, l_α): a task without a column takes Formation's
"""
from __future__ import annotations

# the values every task shares: Table 2's common rows, and the setup of section 5 and appendix J.2
SHARED = {
    "M": 20000,            # training episodes
    "L": 25,               # episode length
    "l_Q": 5e-3,           # critic learning rate
    "gamma": 0.95,
    "tau": 0.01,           # target smoothing
    "log_lambda_0": 0.5,
    "log_alpha_0": 0.0,
    "H_0": -2.0,           # target entropy
    "B": 500_000,          # replay buffer size, transitions
    "D": 256,              # batch size
    "N": 10,               # section 5: ten agents
    "graph": "random",     # J.2: a random graph each round ...
    "density": 0.4,        # ... with 18 of the 45 links
    "hidden": 128,         # J.2: 128 neurons per hidden layer
    "critic": "gnn",       # J.2: a GNN critic
    "gradient_steps": 1,   # J.2: one gradient step after each episode
}

# the rows of Table 2 that differ between tasks: b̄, l_π, l_λ, l_α
COLUMNS = {
    "aggregation": {"b_bar": 0.0, "l_pi": 3e-4, "l_lambda": 3e-5, "l_alpha": 3e-4},
    "swapping": {"b_bar": 0.0, "l_pi": 4e-4, "l_lambda": 2e-5, "l_alpha": 4e-4},
    "formation": {"b_bar": 2.0, "l_pi": 4e-4, "l_lambda": 3e-5, "l_alpha": 4e-4},
    # appendix J.6's customized 3D Formation: Table 2 has no column for it, so Formation's values
    "formation3d": {"b_bar": 2.0, "l_pi": 4e-4, "l_lambda": 3e-5, "l_alpha": 4e-4},
}
TASKS = tuple(COLUMNS)

_SETUP = ("N = 10, 18 of 45 links per round (density 0.4), 128 hidden units, GNN critic, one gradient step per "
          "episode: section 5 and appendix J.2")
SOURCES = {
    "aggregation": f"DPDAC-ER paper, Table 2 (Aggregation column); {_SETUP}",
    "swapping": f"DPDAC-ER paper, Table 2 (Swapping column); {_SETUP}",
    "formation": f"DPDAC-ER paper, Table 2 (Formation column); {_SETUP}",
    "formation3d": ("DPDAC-ER paper, appendix J.6 (customized 3D Formation; Table 2 has no column for it: "
                    f"Formation's values); {_SETUP}"),
}


def config(task: str) -> dict:
    """The paper's whole setting of one task (a fresh dict): ``task``, ``source`` and every value by its name."""
    if task not in COLUMNS:
        raise ValueError(f"Table 2 has no column for task {task!r} (it has {', '.join(TASKS)})")
    return {"task": task, "source": SOURCES[task], **SHARED, **COLUMNS[task]}


def per_task(task: str) -> tuple[float, float, float, float]:
    """(b̄, l_π, l_λ, l_α) of ``task``; a task without a column (the toy) takes Formation's."""
    col = COLUMNS.get(task, COLUMNS["formation"])
    return col["b_bar"], col["l_pi"], col["l_lambda"], col["l_alpha"]
