"""The env server's own settings (the ``env`` section of config.json). Zenoh-free, so the launcher can build and
write them without importing the server."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class EnvConfig:
    """What the env server serves."""

    task_kwargs: str = field(default="", metadata={"help": "extra task arguments, e.g. 'size=0.05,max_cycles=25'"})
