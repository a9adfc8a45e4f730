"""The run's metrics.csv as the env server writes it: the checks a ready report's figures pass before they are shown,
the per-episode row summarised from the reports, and reading the file back (a resumed run, the launcher's progress).
Zenoh-free."""
from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from swarm_consensus.mixing import disagreement
from swarm_proto.messages import ProtocolError, Ready, Reject, check_shape


def count_rows(path: Path) -> int:
    if not path.exists():
        return 0
    with open(path, newline="") as fh:
        return max(0, sum(1 for _ in csv.reader(fh)) - 1)


def read_header(path: Path) -> list[str]:
    with open(path, newline="") as fh:
        return next(csv.reader(fh))


MAX_STATS = 64                      # scalar figures in one ready report, at most
STAT_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}")
MAX_STAT = 1e12                     # |value| of a reported figure, at most
MAX_DIGEST = 65536                  # entries of a ready report's parameter sketch, at most


def check_ready_report(msg: Ready) -> list[str]:
    """A ready report's stats and digest are shown in metrics.csv: a bounded number of named figures and a flat
    float32 sketch, or a counted rejection. Returns the names of figures too large to show (|value| > MAX_STAT): the
    report itself stands, since an honest agent whose critic diverged reports such a loss, and refusing its report
    would hold every episode's barrier for its timeout."""
    if len(msg.stats) > MAX_STATS:
        raise ProtocolError(Reject.RANGE, f"{len(msg.stats)} stats > {MAX_STATS}")
    for name in msg.stats:
        if not STAT_NAME.fullmatch(name):
            raise ProtocolError(Reject.RANGE, f"stat name {name[:70]!r}")
    if msg.digest.ndim != 1 or not 1 <= msg.digest.size <= MAX_DIGEST:
        raise ProtocolError(Reject.SHAPE, f"digest of shape {msg.digest.shape}")
    check_shape(msg.digest, msg.digest.shape, "digest")   # float32
    return [name for name, value in msg.stats.items() if abs(value) > MAX_STAT]


class Summary:
    """Summarises each episode's ready reports into its metrics.csv row; keeps the first full network-average sketch,
    from which the drift of the average is measured."""

    def __init__(self, n_agents: int):
        self.n_agents = n_agents
        self.digest0: np.ndarray | None = None

    def summarise(self, reports: dict[int, Ready], play_s: float, total_s: float, env_rejects: int) -> dict:
        """The metrics.csv figures of one episode from the ready reports that closed it (besides what the
        episode itself measured: return, cost, steps, missing actions)."""
        row = {"agents_ready": len(reports), "play_s": play_s, "episode_s": total_s}
        stats = [r.stats for r in reports.values()]
        # qc_mean and loss_dual: the cost critics' mean estimate on the dual step's batch, which (15) compares
        # with b, and J_D before the step; only the constrained learners report them
        for name in ("lambda", "alpha", "loss_critic_r", "loss_critic_c", "loss_actor", "round_s", "train_s",
                     "qc_mean", "loss_dual"):
            values = [s[name] for s in stats if name in s]
            row[f"{name}_mean"] = float(np.mean(values)) if values else ""
        for i in range(self.n_agents):
            s = reports[i].stats if i in reports else {}
            row[f"lambda_{i}"] = s.get("lambda", "")
            row[f"alpha_{i}"] = s.get("alpha", "")
        digests = [r.digest for r in reports.values()]
        same = bool(digests) and len({d.shape for d in digests}) == 1
        row["disagreement"] = disagreement(np.stack(digests)) if same else ""
        # drift of the network average (meaningful with learning off): sketches are linear, so the mean of the
        # sketches is the sketch of the mean
        if same and len(digests) == self.n_agents:
            mean = np.mean(digests, axis=0)
            if self.digest0 is None:
                self.digest0 = mean
            row["average_drift"] = float(np.linalg.norm(mean - self.digest0) / max(np.linalg.norm(self.digest0), 1e-12))
        else:
            row["average_drift"] = ""
        row["neighbours_missing"] = sum(s.get("neighbours_missing", 0) for s in stats)
        row["agent_rejects"] = sum(s.get("rejected", 0) for s in stats)
        row["env_rejects"] = env_rejects
        return row
