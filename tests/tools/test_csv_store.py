"""launch/csv_store.py: a CSV reads the same whether it is stored plain or compressed, the compressed form is
deterministic, and a missing or unfit file gets a one-line error."""
from __future__ import annotations

import csv

import pytest

from launch.csv_store import compress, csv_exists, find_csv, main, open_csv, stored_path
from launch.plots import read_metrics
from launch.publish_results import copy_csv_rounded

pytestmark = pytest.mark.timeout(60)

ROWS = [["episode", "team_return", "note"], ["0", "-1.5", ""], ["1", "2.25", "x"]]


def write_plain(path):
    with open(path, "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows(ROWS)
    return path


def test_plain_and_compressed_read_alike(tmp_path):
    plain = write_plain(tmp_path / "metrics.csv")
    before = read_metrics(plain)
    size = plain.stat().st_size
    stored, size_in, size_out = compress(plain)
    assert stored.name == "metrics.csv.xz" and not plain.exists() and size_in == size
    assert size_out == stored.stat().st_size
    assert stored_path(plain) == stored and csv_exists(plain)
    after = read_metrics(plain)                       # the plain name finds the compressed file
    assert sorted(after) == ["episode", "team_return"] and after["team_return"].tolist() == [-1.5, 2.25]
    assert {k: v.tolist() for k, v in after.items()} == {k: v.tolist() for k, v in before.items()}
    with open_csv(plain) as f:
        assert list(csv.reader(f)) == ROWS
    write_plain(plain)                                # a plain file (a live run's) is preferred when both exist
    assert stored_path(plain) == plain


def test_compressed_bytes_are_deterministic_and_rounded(tmp_path):
    src = write_plain(tmp_path / "src.csv")
    for name in ("one", "two"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.csv").write_text("stale\n")        # an earlier plain copy is replaced
        copy_csv_rounded(src, tmp_path / name / "metrics.csv", digits=2)
        assert not (tmp_path / name / "metrics.csv").exists()
    one, two = ((tmp_path / n / "metrics.csv.xz").read_bytes() for n in ("one", "two"))
    assert one == two
    with open_csv(tmp_path / "one" / "metrics.csv") as f:
        assert list(csv.reader(f))[1:] == [["0", "-1.5", ""], ["1", "2.2", "x"]]
    assert list(find_csv(tmp_path, "metrics.csv")) == [tmp_path / "one", tmp_path / "two"]


def test_missing_and_bad_input_are_one_line(tmp_path, capsys):
    assert stored_path(tmp_path / "none.csv") is None and not csv_exists(tmp_path / "none.csv")
    with pytest.raises(FileNotFoundError, match="none.csv: no such file"):
        open_csv(tmp_path / "none.csv")
    assert main([]) == 2 and main([str(tmp_path / "none.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 2 and "none.csv is not one" in err
    write_plain(tmp_path / "ok.csv")
    assert main([str(tmp_path / "ok.csv")]) == 0 and (tmp_path / "ok.csv.xz").exists()
    assert "ok.csv.xz:" in capsys.readouterr().out
