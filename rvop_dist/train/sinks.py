"""Metric sinks. Only the driver writes files.

``MetricsWriter.write(step, metrics)``: TensorBoard events, a long-format CSV
``(step, wall_time, name, value)`` that never drops a new key, and a Fanout of both.
``read_metric_rows`` is the one reader of that CSV: the tools, the experiments and the tests
all go through it (or ``read_metrics_csv``, built on it).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol


class MetricsWriter(Protocol):
    def write(self, step: int, metrics: Mapping[str, float]) -> None: ...
    def close(self) -> None: ...


class CsvWriter:
    """Long format, appended and flushed per write (a crash loses at most the current row)."""

    HEADER = ("step", "wall_time", "name", "value")

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        new = not self.path.exists()
        self._file = open(self.path, "a", newline="")
        self._csv = csv.writer(self._file)
        if new:
            self._csv.writerow(self.HEADER)

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        now = time.time()
        self._csv.writerows(MetricRow(step, now, name, value).cells() for name, value in metrics.items())
        self._file.flush()

    def tell(self) -> int:
        """Bytes written so far (every row is flushed): a checkpoint records where it stood."""
        return self._file.tell()

    def close(self) -> None:
        self._file.close()


def trim_csv(path: Path, size: int) -> int:
    """Cut ``path`` back to its first ``size`` bytes (atomically); returns the rows removed.

    A resumed run drops the rows that a stopped or crashed process wrote after its checkpoint, so
    the file reads as if the run had never stopped."""
    from rvop_dist.io import atomic_write_bytes

    data = Path(path).read_bytes()
    if len(data) <= size:
        return 0
    atomic_write_bytes(Path(path), data[:size])
    return data[size:].count(b"\n")


class TensorBoardWriter:
    def __init__(self, log_dir: str | Path, *, purge_step: int | None = None) -> None:
        """``purge_step``: a resumed run; TensorBoard hides the stopped run's events from there on."""
        from torch.utils.tensorboard import SummaryWriter

        self._writer = SummaryWriter(str(log_dir), purge_step=purge_step)

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        for name, value in metrics.items():
            if math.isfinite(float(value)):
                self._writer.add_scalar(name, float(value), step)
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()


class Fanout:
    def __init__(self, *writers: MetricsWriter) -> None:
        self.writers = writers

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        for writer in self.writers:
            writer.write(step, metrics)

    def close(self) -> None:
        for writer in self.writers:
            writer.close()


@dataclass(frozen=True)
class MetricRow:
    """One row of a metrics CSV: ``value`` of ``name`` at env step ``step``, written at
    ``wall_time`` (host clock, Unix seconds)."""

    step: int
    wall_time: float
    name: str
    value: float

    def cells(self) -> tuple[str, str, str, str]:
        """The row as ``CsvWriter`` writes it (a row read back is written back unchanged)."""
        return str(int(self.step)), f"{self.wall_time:.3f}", self.name, _number(self.value)


def read_metric_rows(path: str | Path) -> Iterator[MetricRow]:
    """The rows of a long-format metrics CSV, in file order.

    A row that does not parse is skipped: the file is appended while a run goes on, and a kill
    can cut the row being written, so a reader sees a partial last line."""
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            try:
                yield MetricRow(int(row["step"]), float(row["wall_time"]), row["name"], float(row["value"]))
            except (KeyError, TypeError, ValueError):  # a short row gives None fields
                continue


def read_metrics_csv(path: str | Path) -> dict[str, list[tuple[int, float]]]:
    """name -> [(step, value), ...] from a long-format metrics CSV (``read_metric_rows``)."""
    series: dict[str, list[tuple[int, float]]] = {}
    for row in read_metric_rows(path):
        series.setdefault(row.name, []).append((row.step, row.value))
    return series


def write_metric_rows(path: str | Path, rows: Iterable[MetricRow]) -> int:
    """A new metrics CSV at ``path`` (replaced if there) holding ``rows``; returns how many."""
    count = 0
    with open(path, "w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(CsvWriter.HEADER)
        for row in rows:
            out.writerow(row.cells())
            count += 1
    return count


def _number(value: float) -> str:
    """Counters (updates, transitions) exactly, other values to 7 significant digits."""
    v = float(value)
    if v.is_integer() and abs(v) < 2**53:
        return str(int(v))
    return f"{v:.7g}"
