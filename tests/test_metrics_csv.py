"""The one reader of a run's metrics.csv (``sinks.read_metric_rows``) against the writer."""

from __future__ import annotations

from rvop_dist.train.sinks import CsvWriter, MetricRow, read_metric_rows, read_metrics_csv, write_metric_rows


def test_rows_read_back_as_the_writer_wrote_them(tmp_path):
    path = tmp_path / "metrics.csv"
    writer = CsvWriter(path)
    writer.write(10, {"time/updates": 3, "charts/success_rate": 0.1234567891})
    writer.write(20, {"time/updates": 7.0})
    writer.close()
    rows = list(read_metric_rows(path))
    assert [(r.step, r.name, r.value) for r in rows] == [
        (10, "time/updates", 3.0),
        (10, "charts/success_rate", 0.1234568),  # 7 significant digits
        (20, "time/updates", 7.0),
    ]
    series = read_metrics_csv(path)
    assert series == {"time/updates": [(10, 3.0), (20, 7.0)], "charts/success_rate": [(10, 0.1234568)]}


def test_a_row_cut_by_a_kill_or_still_being_written_is_skipped(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("step,wall_time,name,value\n10,1.000,a,1\n20,2.000,a,\n30,3.000,b\n40,4.0")
    assert [(r.step, r.name) for r in read_metric_rows(path)] == [(10, "a")]


def test_rows_written_back_are_the_lines_read(tmp_path):
    source, copy = tmp_path / "metrics.csv", tmp_path / "copy.csv"
    text = (
        "step,wall_time,name,value\n"
        "10,1700000000.125,a,1\n10,1700000000.125,b,nan\n20,1700000001.500,a,2.5e-08\n"
    )
    source.write_text(text)
    assert write_metric_rows(copy, read_metric_rows(source)) == 3
    assert copy.read_text().replace("\r\n", "\n") == text
    assert MetricRow(5, 1.0, "x", 2.0).cells() == ("5", "1.000", "x", "2")
