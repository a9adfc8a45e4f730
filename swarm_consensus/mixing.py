"""One consensus step x_i <- Σ_j w(i,j) x_j over N_i ∪ {i} (Algorithm 1, lines 20-31). Pure numpy."""
from __future__ import annotations

import numpy as np


def mix(own: dict[str, np.ndarray], received: dict[int, dict[str, np.ndarray]], weights: dict[int, float],
        self_weight: float, clip: float = 0.0) -> tuple[dict[str, np.ndarray], float]:
    """Weighted average of own and neighbours' parameter vectors.

    A neighbour in ``weights`` whose vectors are missing from ``received`` is a failed link: its weight goes
    to self, so the row stays stochastic. With ``clip`` > 0 the mix is self-centred clipping, for untrusted
    neighbours: x_i + Σ_j w(i,j) clip(x_j - x_i, clip), each difference scaled down to norm ``clip`` at most
    (the same as the plain average when no difference is that large). Returns the mixed vectors and the self
    weight actually used."""
    w_self = self_weight + sum(w for j, w in weights.items() if j not in received)
    out = {}
    for name, x in own.items():
        if clip > 0:
            x64 = x.astype(np.float64)
            acc = x64.copy()
            for j, params in received.items():
                diff = params[name].astype(np.float64) - x64
                norm = float(np.linalg.norm(diff))
                acc += weights[j] * (diff * min(1.0, clip / norm) if norm > 0 else diff)
            out[name] = acc.astype(x.dtype)
        else:
            # in the vectors' own precision (float32 parameters: a rounding of ~1e-7 of their size per round), in
            # place: at 250k parameters and 4 neighbours this is ~0.5 ms, the float64 round trip was ~2.5 ms
            acc = np.multiply(x, x.dtype.type(w_self) if x.dtype.kind == "f" else w_self)
            tmp = np.empty_like(acc)
            for j, params in received.items():
                np.multiply(params[name], acc.dtype.type(weights[j]), out=tmp)
                acc += tmp
            out[name] = acc.astype(x.dtype, copy=False)
    return out, w_self


def disagreement(vectors: np.ndarray) -> float:
    """max_i ‖x_i - x̄‖ over the rows of ``vectors``."""
    vectors = np.asarray(vectors, dtype=np.float64)
    return float(np.linalg.norm(vectors - vectors.mean(axis=0), axis=1).max()) if len(vectors) else 0.0
