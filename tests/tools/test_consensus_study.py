"""launch/consensus_study.py at a tiny size: every variant writes one row per episode, training starts once a
batch is stored, and the plot is drawn."""
from __future__ import annotations

import pytest

from launch.consensus_study import main
from launch.plots import read_metrics

pytestmark = pytest.mark.timeout(120)


def test_tiny_study_writes_every_variant(tmp_path):
    assert main(["--agents", "3", "--episodes", "12", "--hidden", "16", "--buffer-size", "2000", "--workers", "1",
                 "--out", str(tmp_path)]) == 0
    for variant in ("literal", "mixed-targets", "none"):
        m = read_metrics(tmp_path / f"{variant}.csv")
        assert list(m["episode"]) == list(range(12))
        trained = ~(m["loss_critic_r"] != m["loss_critic_r"])        # not NaN: a gradient step was taken
        assert list(trained.nonzero()[0]) == [10, 11]          # 11 episodes of 25 steps first hold a batch of 256
    assert (tmp_path / "consensus_study.png").stat().st_size > 20_000
    with pytest.raises(SystemExit):
        main(["--agents", "1", "--out", str(tmp_path)])
