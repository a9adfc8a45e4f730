"""Learning curves of a run: team return and team cost per episode, smoothed, with the cost threshold."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from launch.csv_store import open_csv


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """The numeric columns of a CSV file, plain or compressed (launch/csv_store.py)."""
    with open_csv(path) as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    out = {}
    for name in rows[0]:
        try:
            out[name] = np.array([float(r[name]) if r[name] != "" else np.nan for r in rows])
        except ValueError:
            continue
    return out


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average of the finite values (the first points average what there is; a window without
    any finite value is NaN: a column such as Q̂_c is empty until the first gradient step)."""
    if window <= 1 or len(y) == 0:
        return y
    y = np.asarray(y, dtype=float)
    finite = np.isfinite(y)
    c = np.cumsum(np.insert(np.where(finite, y, 0.0), 0, 0.0))
    k = np.cumsum(np.insert(finite, 0, False).astype(np.int64))
    n = np.arange(1, len(y) + 1)
    lo = np.maximum(0, n - window)
    count = k[n] - k[lo]
    return np.where(count > 0, (c[n] - c[lo]) / np.maximum(count, 1), np.nan)


def plot_run(metrics_csv: Path, out_png: Path, threshold: float | None, title: str = "") -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = read_metrics(metrics_csv)
    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(10, 3.8))
    if m:
        ep = m["episode"]
        window = max(1, len(ep) // 20)
        for ax, name, label in ((ax_r, "team_return", "team return"), (ax_c, "team_cost", "team cost")):
            ax.plot(ep, m[name], color="0.8", lw=0.8, label="per episode")
            ax.plot(ep, smooth(m[name], window), color="C0", lw=2, label=f"moving mean ({window})")
            ax.set_xlabel("episode")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    if threshold is not None:
        ax_c.axhline(threshold, color="C3", ls="--", label=f"threshold b̄ = {threshold:g}")
    ax_r.legend(loc="lower right", fontsize=8)
    ax_c.legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
