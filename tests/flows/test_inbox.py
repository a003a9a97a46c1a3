"""Inbox layout and sidecar validation (flows.inbox): plain path logic, no prefect."""

from __future__ import annotations

import datetime as dt
import json
import os

import pytest

from flows.inbox import (
    InboxError,
    discover,
    parse_date,
    parse_inbox_path,
    read_sidecar,
    validate_patient_id,
)


def touch(path, text="x"):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


@pytest.mark.parametrize("pid", ["p1", "P001", "a", "a-b_c", "9" * 64, "patient_7-left"])
def test_good_patient_ids(pid):
    assert validate_patient_id(pid) == pid


@pytest.mark.parametrize(
    "pid",
    ["", "../x", "..", ".", "p1'; DROP TABLE sessions; --", "-p1", "_p1", "p 1", "p/1", "p\\1",
     "p1\n", "é1", "a" * 65, "p1;", "p1'", 'p1"', None, 7],
)  # fmt: skip
def test_bad_patient_ids(pid):
    with pytest.raises(InboxError, match="not a valid patient id"):
        validate_patient_id(pid)


def test_dates():
    assert parse_date("2024-02-29") == dt.date(2024, 2, 29)
    for bad in ("2023-02-29", "2025-13-01", "2025-00-10", "2025-1-1", "20250101", "2025-01-01x", ""):
        with pytest.raises(InboxError, match="date"):
            parse_date(bad)


def test_good_paths_and_sidecar(tmp_path):
    inbox = tmp_path / "inbox"
    a = touch(inbox / "p001" / "2025-03-04.bvh")
    b = touch(inbox / "p001" / "2025-03-05_evening take 2.bvh")
    touch(inbox / "p001" / "2025-03-05_evening take 2.json",
          json.dumps({"prescribed_exercise": "squat", "notes": "knee hurt"}))  # fmt: skip
    fa, fb = parse_inbox_path(a, inbox), parse_inbox_path(b, inbox)
    assert fa.ok and fa.meta == {"patient_id": "p001", "recorded_on": dt.date(2025, 3, 4),
                                 "prescribed_exercise": None, "prescribed_exercises": None,
                                 "notes": None}  # fmt: skip
    assert fb.ok and fb.meta["prescribed_exercise"] == "squat" and fb.meta["notes"] == "knee hurt"
    assert fb.meta["recorded_on"] == dt.date(2025, 3, 5) and fb.sidecar is not None


def test_sidecar_prescribes_a_routine(tmp_path):
    inbox = tmp_path / "inbox"
    f = touch(inbox / "p001" / "2025-03-04.bvh")
    touch(inbox / "p001" / "2025-03-04.json", json.dumps({"prescribed_exercises": ["squat", "lunge"]}))
    got = parse_inbox_path(f, inbox)
    assert got.ok and got.meta["prescribed_exercises"] == ["squat", "lunge"]
    assert got.meta["prescribed_exercise"] is None


def test_sidecar_overrides_patient_and_date(tmp_path):
    inbox = tmp_path / "inbox"
    f = touch(inbox / "p001" / "2025-03-04.bvh")
    touch(inbox / "p001" / "2025-03-04.json", json.dumps({"patient_id": "p002", "recorded_on": "2025-03-01"}))
    got = parse_inbox_path(f, inbox)
    assert got.ok and got.meta["patient_id"] == "p002" and got.meta["recorded_on"] == dt.date(2025, 3, 1)


@pytest.mark.parametrize(
    "body, match",
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "must hold a JSON object"),
        (json.dumps({"prescribed": "squat"}), "unknown keys"),
        (json.dumps({"patient_id": "../../etc"}), "not a valid patient id"),
        (json.dumps({"patient_id": "p1'; DROP TABLE sessions; --"}), "not a valid patient id"),
        (json.dumps({"recorded_on": "2025-02-30"}), "not a real date"),
        (json.dumps({"notes": 5}), "must be a string or null"),
        (json.dumps({"notes": "x" * 10000}), "longer than"),
        (b"\xff\xfe garbage", "not valid JSON"),
        (json.dumps({"prescribed_exercises": "squat"}), "must be a list"),
        (json.dumps({"prescribed_exercises": ["squat", 3]}), "must be a list"),
        (json.dumps({"prescribed_exercises": [""]}), "must be a list"),
        (json.dumps({"prescribed_exercises": ["squat"] * 65}), "at most 64"),
    ],
)
def test_bad_sidecar_becomes_error(tmp_path, body, match):
    inbox = tmp_path / "inbox"
    f = touch(inbox / "p001" / "2025-03-04.bvh")
    side = inbox / "p001" / "2025-03-04.json"
    side.write_bytes(body if isinstance(body, bytes) else body.encode())
    got = parse_inbox_path(f, inbox)
    assert not got.ok and got.meta == {}
    assert str(f) in got.error and "2025-03-04.json" in got.error
    assert match in got.error
    with pytest.raises(InboxError, match=match):
        read_sidecar(side)


def test_discover_reports_every_misfit(tmp_path):
    inbox = tmp_path / "inbox"
    good = touch(inbox / "p001" / "2025-03-04.bvh")
    upper = touch(inbox / "p002" / "2025-03-04_B.BVH")
    top = touch(inbox / "2025-03-04.bvh")
    deep = touch(inbox / "p001" / "sub" / "2025-03-04.bvh")
    bad_pid = touch(inbox / "p1'; DROP TABLE sessions; --" / "2025-03-04.bvh")
    dash = touch(inbox / "-rf" / "2025-03-04.bvh")
    bad_date = touch(inbox / "p001" / "2025-02-30.bvh")
    no_date = touch(inbox / "p001" / "morning.bvh")
    touch(inbox / "p001" / "notes.txt")  # not a recording: ignored
    touch(inbox / "p001" / ".2025-03-06.bvh.part")  # upload in progress: ignored
    touch(inbox / ".hidden" / "2025-03-06.bvh")  # hidden folder: ignored
    outside = touch(tmp_path / "secret" / "2025-03-07.bvh")
    os.symlink(outside, inbox / "p001" / "2025-03-07.bvh")
    os.symlink(outside.parent, inbox / "p009")

    got = {f.path: f for f in discover(inbox)}
    assert got[good].ok and got[upper].ok and got[upper].meta["patient_id"] == "p002"
    expect = {
        top: "inbox top level",
        deep: "nested",
        bad_pid: "not a valid patient id",
        dash: "not a valid patient id",
        bad_date: "not a real date",
        no_date: "does not start with a date",
        inbox / "p001" / "2025-03-07.bvh": "symbolic link",
        inbox / "p009": "symbolic link",
    }
    for path, match in expect.items():
        assert not got[path].ok, path
        assert match in got[path].error and str(path) in got[path].error
    assert set(got) == {good, upper, *expect}
    assert [f.path for f in discover(inbox)] == sorted(got)


def test_missing_inbox_is_empty(tmp_path):
    assert discover(tmp_path / "nope") == []


def test_parse_outside_inbox(tmp_path):
    f = touch(tmp_path / "elsewhere" / "p1" / "2025-01-01.bvh")
    got = parse_inbox_path(f, tmp_path / "inbox")
    assert not got.ok and "not inside the inbox" in got.error


# ------------------------------------------------------------------ issue 12: FIFOs, devices, sidecar types


def test_fifo_in_the_inbox_is_a_layout_error_and_never_opened(tmp_path):
    """A FIFO named like a recording hung the night for ever: it is refused without opening it."""
    good = touch(tmp_path / "p1" / "2025-03-04.bvh")
    fifo = tmp_path / "p1" / "2025-03-05.bvh"
    os.mkfifo(fifo)
    found = {f.path.name: f for f in discover(tmp_path)}
    assert found[good.name].ok
    assert not found[fifo.name].ok and "FIFO" in found[fifo.name].error and "not a regular file" in found[fifo.name].error


def test_fifo_sidecar_is_an_error_not_a_hang(tmp_path):
    bvh = touch(tmp_path / "p1" / "2025-03-04.bvh")
    os.mkfifo(tmp_path / "p1" / "2025-03-04.json")
    f = parse_inbox_path(bvh, tmp_path)
    assert not f.ok and "sidecar 2025-03-04.json" in f.error and "FIFO" in f.error


def test_file_sha256_refuses_fifos_and_counts_its_limit(tmp_path):
    from flows.inbox import file_sha256
    from pipeline.errors import InputFileError

    fifo = tmp_path / "x.bvh"
    os.mkfifo(fifo)
    with pytest.raises(InputFileError, match="FIFO"):
        file_sha256(fifo)
    big = touch(tmp_path / "big.bvh", "x" * 100)
    with pytest.raises(InputFileError, match="size limit of 99 bytes"):
        file_sha256(big, max_bytes=99)


@pytest.mark.parametrize("value", [True, False, 1, "no", ["x"]])
def test_sidecar_values_of_the_wrong_type_are_errors(tmp_path, value):
    """Booleans given as strings (or anything but a string) are errors, never coerced. The inbox
    sidecar holds text only; the template sidecar's ``trim_idle = "no"`` is refused too."""
    p = touch(tmp_path / "p1" / "2025-03-04.json", json.dumps({"notes": value}))
    if isinstance(value, str):
        assert read_sidecar(p) == {"notes": "no"}  # text is text
    else:
        with pytest.raises(InboxError, match="must be a string or null"):
            read_sidecar(p)


def test_template_sidecar_boolean_as_string_is_an_error(tmp_path):
    from pipeline.bvh_write import write_bvh
    from pipeline.errors import LibraryError
    from pipeline.synth import EXERCISES, make_template
    from pipeline.templates import load_library

    write_bvh(make_template(EXERCISES["squat"], seed=1), tmp_path / "squat.bvh")
    (tmp_path / "squat.toml").write_text('trim_idle = "no"\n')
    with pytest.raises(LibraryError, match="trim_idle"):
        load_library(tmp_path)
