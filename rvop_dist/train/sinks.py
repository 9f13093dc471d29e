"""Metric sinks. Only the driver writes files.

``MetricsWriter.write(step, metrics)``: TensorBoard events, a long-format CSV
``(step, wall_time, name, value)`` that never drops a new key, and a Fanout of both.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Mapping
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
        for name, value in metrics.items():
            self._csv.writerow((step, f"{now:.3f}", name, _number(value)))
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


def read_metrics_csv(path: str | Path) -> dict[str, list[tuple[int, float]]]:
    """name -> [(step, value), ...] from a long-format metrics CSV."""
    series: dict[str, list[tuple[int, float]]] = {}
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            series.setdefault(row["name"], []).append((int(row["step"]), float(row["value"])))
    return series


def _number(value: float) -> str:
    """Counters (updates, transitions) exactly, other values to 7 significant digits."""
    v = float(value)
    if v.is_integer() and abs(v) < 2**53:
        return str(int(v))
    return f"{v:.7g}"
