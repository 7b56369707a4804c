"""The records file of a sweep: exact round trip, complete chunks kept on resume, other settings refused."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.core.errors import SweepInputError
from stlqp.sweep_chunk import SweepRecord
from stlqp.sweep_store import MANIFEST_FILE, RECORDS_FILE, SweepStore, record_from_line, record_line

MANIFEST = {"format": 1, "seed": 3, "samples": 6, "box": [[0.0, 0.0], [1.0, 1.0]], "chunks": [[0, 0, 3], [0, 3, 3]]}
SIZES = {0: 3, 1: 3}

floats = st.floats(allow_nan=False)
records = st.builds(
    SweepRecord,
    index=st.integers(0, 10**6),
    x0=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=4).map(tuple),
    satisfied=st.booleans(),
    robustness=floats,
    qp_failures=st.integers(0, 10**6),
    max_slack=floats,
    diverged=st.booleans(),
    point=st.integers(0, 1000),
    failed=st.booleans(),
    error=st.text(max_size=40),
)


@settings(max_examples=200, deadline=None)
@given(record=records, margin=st.floats(allow_nan=False, allow_infinity=False))
def test_a_record_read_back_is_the_record_written(record, margin):
    line = record_line(7, record, {"controller.margin": margin})
    assert "\n" not in line
    data = json.loads(line)
    assert record_from_line(data) == record  # floats to the last bit, infinities included
    assert data["chunk"] == 7 and data["controller.margin"] == margin


def _record(index: int, robustness: float = 0.05) -> SweepRecord:
    return SweepRecord(index, (float(index), -1.0), robustness > 0, robustness, 0, 0.0)


def test_resume_keeps_complete_chunks_and_drops_a_cut_tail(tmp_path):
    store = SweepStore(tmp_path)
    store.start(MANIFEST)
    assert (tmp_path / RECORDS_FILE).read_text() == "" and json.loads(
        (tmp_path / MANIFEST_FILE).read_text()
    ) == MANIFEST
    store.append(1, [_record(3), _record(4, -math.inf), _record(5)], {})  # chunks arrive in any order
    with (tmp_path / RECORDS_FILE).open("a") as out:  # chunk 0 cut short by an interruption
        out.write(record_line(0, _record(0), {}) + "\n" + record_line(0, _record(1), {})[:30])
    assert store.kept(SIZES) == 1
    kept = store.resume(MANIFEST, SIZES)
    assert kept == {1: [_record(3), _record(4, -math.inf), _record(5)]}
    lines = (tmp_path / RECORDS_FILE).read_text().splitlines()
    assert [json.loads(line)["index"] for line in lines] == [3, 4, 5]  # the partial chunk is gone
    store.append(0, [_record(0), _record(1), _record(2)], {})
    assert store.resume(MANIFEST, SIZES) == {0: [_record(0), _record(1), _record(2)], 1: kept[1]}


def test_resume_refuses_another_sweep_or_an_empty_folder(tmp_path):
    store = SweepStore(tmp_path)
    with pytest.raises(SweepInputError, match=f"holds no sweep to resume \\(no {MANIFEST_FILE}\\)"):
        store.resume(MANIFEST, SIZES)
    store.start(MANIFEST)
    with pytest.raises(SweepInputError) as info:
        store.resume({**MANIFEST, "seed": 4}, SIZES)
    assert "seed: the sweep there has 3, this command 4" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(SweepInputError, match="box: the sweep there has"):
        store.resume({**MANIFEST, "box": None}, SIZES)
    store.resume({**MANIFEST, "box": ((0.0, 0.0), (1.0, 1.0))}, SIZES)  # tuples or lists: the same sweep


def test_pandas_loads_the_records_as_a_table(tmp_path):
    pandas = pytest.importorskip("pandas")
    store = SweepStore(tmp_path)
    store.start(MANIFEST)
    store.append(0, [_record(0), _record(1, -math.inf), _record(2)], {"controller.margin": 0.1})
    table = pandas.read_json(tmp_path / RECORDS_FILE, lines=True)
    assert list(table["index"]) == [0, 1, 2] and list(table["controller.margin"]) == [0.1] * 3
    assert table["robustness"].dtype.kind == "f" and table["robustness"][1] == -math.inf
    assert {"chunk", "point", "x0", "satisfied", "diverged", "failed", "error"} <= set(table.columns)
