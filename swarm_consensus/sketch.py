"""The parameter digest of a ready report (part of the Ready contract): a fixed linear count-sketch, the same
for every agent, so the env server can estimate consensus disagreement without ever holding parameters. Pure numpy."""
from __future__ import annotations

import numpy as np


class Sketch:
    """A fixed linear count-sketch of a parameter vector: d = Σ_p s_p x_p e_{h(p)}, with random signs s_p = ±1 and
    buckets h(p) = p mod size. Every agent uses the same (h, s), so ‖d_i - d̄‖ estimates ‖x_i - x̄‖ (the random
    signs make E‖d‖² = ‖x‖² whatever the buckets) and follows the same consensus recursion exactly. Buckets in
    rows of ``size`` make the sketch a multiply and a column sum (~1 ms for 700k parameters, where a
    ``bincount`` over random buckets took ~5 ms)."""

    def __init__(self, length: int, size: int, seed: int = 20240501):
        rng = np.random.default_rng(seed)
        self.sign = rng.choice(np.array([-1.0, 1.0], np.float32), length)
        self.size = size
        self.length = length

    @property
    def bucket(self) -> np.ndarray:
        return np.arange(self.length) % self.size

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float32)
        full = len(x) - len(x) % self.size
        signed = np.multiply(x, self.sign, dtype=np.float64)
        out = signed[:full].reshape(-1, self.size).sum(axis=0) if full else np.zeros(self.size)
        out[:len(x) - full] += signed[full:]
        return out.astype(np.float32)
