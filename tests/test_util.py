"""util: the evaluation JSON layout and the gzipped training logs kept under docs/training."""

import gzip
import json

from newton_go2.util import iterations_done, json_one_key_per_line, jsonl_file, read_jsonl


def test_one_key_per_line_round_trips_and_is_compact():
    obj = {"summary": {"SR": 0.5, "FR": 0.25}, "episodes": {"steps": list(range(50))}, "b": None, "a": "x"}
    text = json_one_key_per_line(obj)
    assert json.loads(text) == obj
    lines = text.splitlines()
    assert lines[0] == "{" and lines[-1] == "}" and len(lines) == len(obj) + 2  # one key a line
    assert [ln.split(":")[0].strip() for ln in lines[1:-1]] == ['"a"', '"b"', '"episodes"', '"summary"']  # sorted
    assert len(text) < len(json.dumps(obj, indent=2)) / 2
    assert json_one_key_per_line(dict(reversed(list(obj.items())))) == text  # same input, same bytes


def test_read_jsonl_takes_the_gzipped_log_where_only_that_exists(tmp_path):
    rows = [{"iteration": i, "mean_reward": 0.1 * i} for i in range(7)]
    (tmp_path / "progress.jsonl.gz").write_bytes(gzip.compress("".join(json.dumps(r) + "\n" for r in rows).encode()))
    assert jsonl_file(tmp_path / "progress.jsonl").name == "progress.jsonl.gz"
    assert read_jsonl(tmp_path / "progress.jsonl") == rows
    assert iterations_done(tmp_path) == 7
    (tmp_path / "progress.jsonl").write_text(json.dumps({"iteration": 0}) + "\n")  # a plain file wins
    assert iterations_done(tmp_path) == 1
    assert read_jsonl(tmp_path / "missing.jsonl") == []
