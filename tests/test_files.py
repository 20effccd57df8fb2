"""Atomic writers: a completed write replaces the file; a failed one leaves the old file and
no temporary file behind."""
import pytest

from magflex.io.files import AtomicWriteError, atomic_write_text, write_csv, write_json


def test_atomic_write_replaces_and_leaves_nothing_else(tmp_path):
    p = tmp_path / "a.txt"
    atomic_write_text(p, "old")
    atomic_write_text(p, "new")
    assert p.read_text() == "new"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.txt"]


def test_failed_write_keeps_the_old_file_and_no_temporary(tmp_path):
    p = tmp_path / "a.txt"
    atomic_write_text(p, "old")
    with pytest.raises(TypeError):
        atomic_write_text(p, 12345)          # not text: the write fails midway
    assert p.read_text() == "old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.txt"]


def test_unwritable_folder_is_an_input_error(tmp_path):
    with pytest.raises(AtomicWriteError, match="cannot write"):
        atomic_write_text(tmp_path / "missing" / "a.txt", "x")


def test_json_and_csv_round_trip(tmp_path):
    import csv
    import json
    write_json(tmp_path / "x.json", {"B_T": 0.1, "ok": True})
    assert json.loads((tmp_path / "x.json").read_text()) == {"B_T": 0.1, "ok": True}
    write_csv(tmp_path / "x.csv", [{"B_T": 0.1, "dL_m": -2e-5}, {"B_T": 0.2, "dL_m": -8e-5}])
    rows = list(csv.DictReader(open(tmp_path / "x.csv")))
    assert [float(r["dL_m"]) for r in rows] == [-2e-5, -8e-5]
