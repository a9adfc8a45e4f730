"""The TensorBoard mirror of a run's CSV files: values, steps, rows still being written, and rebuilds."""
from __future__ import annotations

import pytest

pytest.importorskip("tensorboard")

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

from launch.tensorboard_log import TensorBoardMirror, main  # noqa: E402

pytestmark = pytest.mark.timeout(60)


def scalars(folder, tag):
    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    acc.Reload()
    return [(e.step, round(e.value, 6)) for e in acc.Scalars(tag)]


def test_mirror_appends_complete_rows_and_skips_non_numbers(tmp_path):
    (tmp_path / "metrics.csv").write_text("episode,team_return,team_cost,note\n0,-3.5,1.25,x\n1,-2.0,nan,y\n2,-1.")
    (tmp_path / "agent_1.csv").write_text("episode,lambda,neighbours\n0,1.5,0;2\n")
    board = TensorBoardMirror(tmp_path, enabled=True)
    # row 2 of metrics.csv is still being written; nan and text cells are not scalars
    assert board.poll() == 2 + 1 + 1
    with open(tmp_path / "metrics.csv", "a") as f:
        f.write("5,0.75,z\n")
    with open(tmp_path / "agent_1.csv", "a") as f:
        f.write("1,1.25,0\n")
    assert board.poll() == 2 + 2
    board.close()
    assert scalars(tmp_path / "tensorboard" / "swarm", "team_return") == [(0, -3.5), (1, -2.0), (2, -1.5)]
    assert scalars(tmp_path / "tensorboard" / "swarm", "team_cost") == [(0, 1.25), (2, 0.75)]
    assert scalars(tmp_path / "tensorboard" / "agent_1", "lambda") == [(0, 1.5), (1, 1.25)]
    assert scalars(tmp_path / "tensorboard" / "agent_1", "neighbours") == [(1, 0.0)]


def test_a_new_mirror_rebuilds_from_the_csv_without_duplicate_episodes(tmp_path):
    (tmp_path / "metrics.csv").write_text("episode,team_return\n0,1\n1,2\n")
    first = TensorBoardMirror(tmp_path, enabled=True)
    first.close()
    with open(tmp_path / "metrics.csv", "a") as f:      # a resumed run appends
        f.write("2,3\n")
    second = TensorBoardMirror(tmp_path, enabled=True)
    second.close()
    assert scalars(tmp_path / "tensorboard" / "swarm", "team_return") == [(0, 1.0), (1, 2.0), (2, 3.0)]


def test_cli_converts_finished_runs_and_names_a_folder_without_csv(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("episode,team_return\n0,1\n")
    assert main([str(run)]) == 0
    assert "1 scalars from 1 CSV files" in capsys.readouterr().out
    assert main([str(tmp_path / "empty")]) == 2
    assert "no metrics.csv" in capsys.readouterr().err


def test_disabled_mirror_writes_nothing(tmp_path):
    (tmp_path / "metrics.csv").write_text("episode,team_return\n0,1\n")
    board = TensorBoardMirror(tmp_path, enabled=False)
    assert board.poll() == 0
    board.close()
    assert not (tmp_path / "tensorboard").exists()
