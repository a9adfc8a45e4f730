"""CSV files as results/ stores them: compressed, read as if they were plain.

Live runs write and append plain ``x.csv``; what ``publish_results collect`` copies into results/ is stored
xz-compressed as ``x.csv.xz`` (about a quarter of the size). Every loader opens a CSV through ``open_csv``, which
reads ``x.csv`` when it exists and otherwise ``x.csv.xz`` (or ``x.csv.gz``), so it never needs to know which
one a folder holds. The compressed form is deterministic (xz records no time stamp or file name): the same rows
always give the same bytes. To store plain CSVs the same way (e.g. what launch/toy_study.py wrote):

    python -m launch.csv_store results/toy/*.csv      # writes x.csv.xz with the same bytes inside, removes x.csv
"""
from __future__ import annotations

import csv
import gzip
import lzma
import sys
from pathlib import Path
from typing import IO, Iterator

COMPRESSED = {".xz": lzma.open, ".gz": gzip.open}
STORED_SUFFIX = ".xz"


def stored_path(path: Path | str) -> Path | None:
    """The file that holds the CSV ``path``: ``path`` itself, else its ``.xz`` or ``.gz`` form; None if none."""
    path = Path(path)
    for candidate in (path, *(path.with_name(path.name + s) for s in COMPRESSED)):
        if candidate.is_file():
            return candidate
    return None


def csv_exists(path: Path | str) -> bool:
    return stored_path(path) is not None


def open_csv(path: Path | str) -> IO[str]:
    """Open the CSV ``path`` (plain or compressed, see ``stored_path``) for reading as text."""
    found = stored_path(path)
    if found is None:
        raise FileNotFoundError(f"{path}: no such file (nor {Path(path).name}.xz or .gz)")
    opener = COMPRESSED.get(found.suffix)
    return opener(found, "rt", newline="") if opener else open(found, newline="")


def open_csv_xz(path: Path | str) -> IO[str]:
    """Open ``path`` + ``.xz`` for writing a compressed CSV as text (``path`` names the plain CSV)."""
    path = Path(path)
    return lzma.open(path.with_name(path.name + STORED_SUFFIX), "wt", newline="", preset=9)


def find_csv(folder: Path | str, name: str) -> Iterator[Path]:
    """The folders at or below ``folder`` that hold the CSV ``name`` (plain or compressed), in path order."""
    seen = set()
    for hit in sorted(Path(folder).rglob(name + "*")):
        if hit.is_file() and hit.name in (name, *(name + s for s in COMPRESSED)) and hit.parent not in seen:
            seen.add(hit.parent)
            yield hit.parent


def _rounded(cell: str, digits: int) -> str:
    try:
        int(cell)
        return cell
    except ValueError:
        pass
    try:
        return format(float(cell), f".{digits}g")
    except ValueError:
        return cell


def copy_csv_rounded(src: Path, dst: Path, digits: int = 7) -> None:
    """Copy a CSV file with every non-integer number written to ``digits`` significant digits, stored
    compressed as ``dst`` + ``.xz``; a plain ``dst`` of an earlier copy is removed."""
    with open_csv(src) as fin, open_csv_xz(dst) as fout:
        reader, writer = csv.reader(fin), csv.writer(fout, lineterminator="\n")
        writer.writerow(next(reader, []))
        for row in reader:
            writer.writerow([_rounded(cell, digits) for cell in row])
    Path(dst).unlink(missing_ok=True)


def compress(path: Path | str) -> tuple[Path, int, int]:
    """Store the plain CSV ``path`` as ``path`` + ``.xz`` (the same bytes inside) and remove ``path``; returns
    the new file and the sizes before and after."""
    path = Path(path)
    data, dst = path.read_bytes(), path.with_name(path.name + STORED_SUFFIX)
    with lzma.open(dst, "wb", preset=9) as fout:
        fout.write(data)
    path.unlink()
    return dst, len(data), dst.stat().st_size


def main(argv: list[str] | None = None) -> int:
    paths = [Path(a) for a in (sys.argv[1:] if argv is None else argv)]
    bad = [p for p in paths if p.suffix != ".csv" or not p.is_file()]
    if not paths or bad:
        print(f"csv_store: give plain .csv files to compress{f' ({bad[0]} is not one)' if bad else ''}",
              file=sys.stderr)
        return 2
    for p in paths:
        dst, before, after = compress(p)
        print(f"{dst}: {before} -> {after} bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
