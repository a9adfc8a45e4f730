"""The topology service's settings (the ``topology`` section of config.json). Zenoh-free, so the launcher can build
and write them without importing the service."""
from __future__ import annotations

from dataclasses import dataclass, field

from swarm_consensus.graph import GRAPH_MODES


@dataclass
class TopologyConfig:
    """The communication graph G_k of each consensus round."""

    graph: str = field(default="random", metadata={"help": "random (density of all links), all, none",
                                                   "choices": GRAPH_MODES})
    density: float = field(default=0.4, metadata={"help": "fraction of all N(N-1)/2 links per round (paper: 18/45)"})
    link_failure_rate: float = field(default=0.0, metadata={"help": "each chosen link fails with this probability"})

    def validate(self) -> None:
        if not 0.0 <= self.density <= 1.0 or not 0.0 <= self.link_failure_rate <= 1.0:
            raise ValueError("density and link_failure_rate must lie in [0, 1]")
