"""A run's metrics.jsonl: read back as written, a last line cut short by a kill left out, a broken line before
it named, and a resumed run's records past its checkpoint dropped."""

import json

import pytest

from fiptr.metrics_log import METRICS, MetricsLog, read_metrics, truncate_metrics


def write_log(run, records, tail=""):
    log = MetricsLog(run / METRICS)
    for record in records:
        log.write(record)
    log.close()
    with open(run / METRICS, "a") as f:
        f.write(tail)


def test_records_read_back_in_the_order_written(tmp_path):
    records = [{"step": 10, "loss": 2.5}, {"step": 10, "split": "val", "vpq_near": 0.25}, {"step": 20, "loss": 1.0}]
    write_log(tmp_path, records)
    assert read_metrics(tmp_path) == records


def test_a_last_line_cut_short_by_a_kill_is_left_out(tmp_path):
    write_log(tmp_path, [{"step": 10, "loss": 2.5}], tail='{"step": 20, "lo')
    assert read_metrics(tmp_path) == [{"step": 10, "loss": 2.5}]


@pytest.mark.parametrize("text, expected", [('{"step": 0}\n{"step": 1\n{"step": 2}\n', "line 2 is not a JSON record"),
                                            ('{"step": 0}\n[1, 2]\n', "line 2 is list, expected a JSON object"),
                                            ('{"step": 0}\n{"step": 1\n', "line 2 is not a JSON record")])  # fmt: skip
def test_a_broken_line_not_cut_short_names_the_file_and_line(tmp_path, text, expected):
    # the last case: a broken last line that ends in a newline was written whole, so it is not a kill's
    (tmp_path / METRICS).write_text(text)
    with pytest.raises(ValueError, match=expected) as e:
        read_metrics(tmp_path)
    assert str(tmp_path / METRICS) in str(e.value)


def test_truncating_keeps_the_records_up_to_the_checkpoint_step(tmp_path):
    records = [{"step": s, "loss": 1.0 / s} for s in (10, 20, 30)] + [{"step": 20, "split": "val"}]
    write_log(tmp_path, records, tail='{"step": 40, "lo')  # killed while writing step 40
    truncate_metrics(tmp_path / METRICS, 20)
    assert read_metrics(tmp_path) == [records[0], records[1], records[3]]
    assert [json.loads(line)["step"] for line in (tmp_path / METRICS).read_text().splitlines()] == [10, 20, 20]
