"""The hash-chained JSONL journal: round trips, the chain against every kind of tampering (the
error names the first bad line), torn tails, resume, canonical form, and fuzzing."""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from harness.core.errors import HarnessError
from harness.station.canonical import canonical_bytes, sha256_hex
from harness.station.journal import (
    END_STATUSES,
    GENESIS,
    RECORD_FIELDS,
    Journal,
    JournalError,
    JournalWriter,
    read_journal,
)

Rec = tuple[str, dict[str, Any]]


def start_fields(unit: str = "SN0001") -> dict[str, Any]:
    return {"unit": unit, "lot": "L1", "station": {"id": "line3", "g_mps2": 9.8152},
            "software": {"version": "0.1.0", "git_revision": ""},
            "hashes": {"station_config": "a" * 64, "product_spec": "b" * 64},
            "plan": {"kind": "sweep", "angles_deg": [0.0, 45.0, 90.0], "runs": 2},
            "axes": {"X": {"address": 72}, "Y": {"address": 73}}, "utc_ms": 1_700_000_000_000}


def sample_records(runs: int = 2, positions: int = 3, end: str | None = "complete") -> list[Rec]:
    recs: list[Rec] = [("start", start_fields())]
    t = 0.0
    for run in range(runs):
        recs.append(("run_start", {"run": run, "mounting": "A", "t_s": t}))
        for i in range(positions):
            t += 3.5
            recs.append(("position", {
                "run": run, "index": i, "commanded_deg": 45.0 * i, "readback_deg": 45.0 * i + 1e-4,
                "t_s": t, "channels": {"X": [12000 + i, 12001 + i], "Y": [-3 - i, 4]}}))
        if run == 0:
            recs.append(("event", {"kind": "retry", "device": "zaber-ascii",
                                   "message": "reply timeout, résumé ✓", "t_s": t}))
        recs.append(("run_end", {"run": run, "t_s": t}))
    if end is not None:
        recs.append(("end", {"status": end, "t_s": t, "utc_ms": 1_700_000_001_000}))
    return recs


def write(path: Path, recs: Sequence[Rec]) -> bytes:
    writer = JournalWriter.create(path, recs[0][1])
    for kind, fields in recs[1:]:
        writer.append(kind, **fields)
    writer.close()
    return path.read_bytes()


def as_records(recs: Sequence[Rec]) -> list[dict[str, Any]]:
    return [{"type": k, **f} for k, f in recs]


def lines_of(data: bytes) -> list[bytes]:
    """The lines of a journal, each with its newline."""
    return data.splitlines(keepends=True)


def bad_line(path: Path, **kw: Any) -> JournalError:
    with pytest.raises(JournalError) as info:
        read_journal(path, **kw)
    err = info.value
    assert str(err).startswith(f"{path}: line {err.line}: ")
    assert len(str(err).splitlines()) == 1
    return err


@pytest.fixture
def journal(tmp_path: Path) -> tuple[Path, bytes, list[Rec]]:
    recs = sample_records()
    path = tmp_path / "SN0001.journal.jsonl"
    return path, write(path, recs), recs


def chain(records: Sequence[dict[str, Any]], dump: Any = canonical_bytes) -> bytes:
    """Lines with correct ``seq``/``prev`` whatever their bytes (``dump`` renders a record)."""
    prev, out = GENESIS, b""
    for seq, rec in enumerate(records):
        raw = dump({**rec, "seq": seq, "prev": prev})
        out += raw + b"\n"
        prev = sha256_hex(raw)
    return out


# ---------------------------------------------------------------------------------------------
# Round trip and the chain's form


def test_round_trip(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, recs = journal
    j = read_journal(path)
    assert isinstance(j, Journal) and j.path == str(path)
    assert list(j.records) == as_records(recs)
    assert j.start == {"type": "start", **start_fields()}
    assert j.end is not None and j.end["status"] == "complete"
    assert j.completed_runs() == [0, 1]
    assert [r["index"] for r in j.of_type("position")] == [0, 1, 2, 0, 1, 2]
    lines = data.split(b"\n")
    assert lines[-1] == b""
    assert j.last_hash == sha256_hex(lines[-2])


def test_every_line_is_canonical_and_chained(journal: tuple[Path, bytes, list[Rec]]) -> None:
    _, data, recs = journal
    prev = GENESIS
    lines = data.split(b"\n")[:-1]
    assert len(lines) == len(recs)
    for seq, raw in enumerate(lines):
        rec = json.loads(raw)
        assert rec["seq"] == seq and rec["prev"] == prev
        assert canonical_bytes(rec) == raw
        prev = sha256_hex(raw)
    assert "résumé ✓".encode() in data  # UTF-8, not \u escapes


def test_an_unfinished_journal_reads_without_end(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    write(path, sample_records(end=None))
    j = read_journal(path)
    assert j.end is None and j.completed_runs() == [0, 1]


def test_missing_and_empty_files(tmp_path: Path) -> None:
    err = bad_line(tmp_path / "none.jsonl")
    assert err.line == 0 and "no such file" in str(err)
    (tmp_path / "empty.jsonl").write_bytes(b"")
    err = bad_line(tmp_path / "empty.jsonl")
    assert err.line == 1 and "empty" in str(err)
    assert isinstance(err, HarnessError)


# ---------------------------------------------------------------------------------------------
# Tampering: the first bad line is named


def test_deleting_a_line(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, recs = journal
    lines = lines_of(data)
    n = len(lines)
    for k in range(n):
        path.write_bytes(b"".join(lines[:k] + lines[k + 1:]))
        if k == n - 1:
            # the last line gone is a valid prefix: an unfinished run (the passport's journal
            # hash is what notices this one)
            j = read_journal(path)
            assert j.end is None and list(j.records) == as_records(recs)[:-1]
        else:
            err = bad_line(path)
            assert err.line == k + 1, (k, str(err))
            assert "seq" in str(err)


def test_swapping_two_lines(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, _ = journal
    lines = lines_of(data)
    n = len(lines)
    for i in range(n):
        for j in range(i + 1, n):
            swapped = list(lines)
            swapped[i], swapped[j] = swapped[j], swapped[i]
            path.write_bytes(b"".join(swapped))
            assert bad_line(path).line == i + 1, (i, j)


def test_duplicating_a_line(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, _ = journal
    lines = lines_of(data)
    for k in range(len(lines)):
        path.write_bytes(b"".join([*lines[:k + 1], lines[k], *lines[k + 1:]]))
        err = bad_line(path)
        assert err.line == k + 2, (k, str(err))


@pytest.mark.parametrize("garbage", [b"x", b"{}", b"[]", b"null", b"\xff\xfe", b" ",
                                     b'{"type":"event"}', b"\x00"])
@pytest.mark.parametrize("end", ["complete", None])
def test_appending_garbage(tmp_path: Path, garbage: bytes, end: str | None) -> None:
    path = tmp_path / "j.jsonl"
    data = write(path, sample_records(end=end))
    n = len(lines_of(data))
    path.write_bytes(data + garbage + b"\n")
    assert bad_line(path).line == n + 1
    assert bad_line(path, allow_torn_tail=True).line == n + 1
    path.write_bytes(data + garbage)  # no newline: a torn tail
    err = bad_line(path)
    assert err.line == n + 1 and "incomplete" in str(err)
    if end == "complete":  # nothing may follow a finished run, torn or not
        assert "after the 'end'" in str(bad_line(path, allow_torn_tail=True))
    else:
        assert len(read_journal(path, allow_torn_tail=True).records) == n


def test_appending_a_copy_of_the_last_line(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, _ = journal
    lines = lines_of(data)
    path.write_bytes(data + lines[-1])
    err = bad_line(path)
    assert err.line == len(lines) + 1 and "after the 'end'" in str(err)


def test_appending_a_chained_record_after_a_complete_end(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    recs = as_records(sample_records())
    path.write_bytes(chain([*recs, {"type": "event", "kind": "note", "device": "d",
                                    "message": "m", "t_s": 0.0}]))
    assert bad_line(path).line == len(recs) + 1


def test_a_truncated_last_line_is_torn(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, recs = journal
    n = len(lines_of(data))
    for cut in (1, 2, 10, len(lines_of(data)[-1]) - 1):
        path.write_bytes(data[:-cut])
        err = bad_line(path)
        assert err.line == n and "incomplete" in str(err)
        j = read_journal(path, allow_torn_tail=True)
        assert list(j.records) == as_records(recs)[:-1]


def test_byte_edits_in_every_line(journal: tuple[Path, bytes, list[Rec]]) -> None:
    """Flip one digit of each line's ``seq`` and one character of each ``prev``."""
    path, data, _ = journal
    lines = lines_of(data)
    for k, line in enumerate(lines):
        for field in (b'"seq":', b'"prev":"'):
            pos = line.index(field) + len(field)
            edited = bytearray(line)
            edited[pos] = ord("7") if edited[pos] != ord("7") else ord("8")
            path.write_bytes(b"".join([*lines[:k], bytes(edited), *lines[k + 1:]]))
            err = bad_line(path)
            assert err.line == k + 1, (k, field, str(err))


def expect_edit_detected(path: Path, data: bytes, line: int, pos: int, new: int) -> None:
    """One byte of line ``line`` (0-based) changed: the error names that line or, when the
    edited line is still well-formed (a payload digit changed), the next one — whose ``prev``
    no longer matches. Only an edit of the last line can go unnoticed by the chain alone."""
    lines = lines_of(data)
    n = len(lines)
    edited = bytearray(lines[line])
    assert edited[pos] != new
    edited[pos] = new
    path.write_bytes(b"".join([*lines[:line], bytes(edited), *lines[line + 1:]]))
    try:
        j = read_journal(path)
    except JournalError as err:
        assert len(str(err).splitlines()) == 1
        if err.line == line + 2:
            assert "hash chain broken" in str(err), str(err)
        else:
            assert err.line == line + 1, (line, pos, new, str(err))
    else:
        assert line == n - 1, f"edit of line {line + 1} of {n} went unnoticed"
        assert j.records[-1] != json.loads(lines[-1])  # it is a different record


@given(st.data())
def test_any_single_byte_edit_names_the_first_bad_line(data: st.DataObject) -> None:
    recs = sample_records(runs=1, positions=2)
    with tempdir() as d:
        path = d / "j.jsonl"
        raw = write(path, recs)
        lines = lines_of(raw)
        line = data.draw(st.integers(0, len(lines) - 1), label="line")
        pos = data.draw(st.integers(0, len(lines[line]) - 1), label="pos")
        new = data.draw(st.integers(0, 255).filter(lambda b: b != lines[line][pos]), label="new")
        expect_edit_detected(path, raw, line, pos, new)


def test_a_payload_edit_is_caught_by_the_next_line(journal: tuple[Path, bytes, list[Rec]]
                                                   ) -> None:
    path, data, _ = journal
    lines = lines_of(data)
    k = 3  # a position record
    pos = lines[k].index(b'"index":') + len(b'"index":')
    edited = lines[k][:pos] + b"9" + lines[k][pos + 1:]
    path.write_bytes(b"".join([*lines[:k], edited, *lines[k + 1:]]))
    err = bad_line(path)
    assert err.line == k + 2 and "hash chain broken" in str(err)


# ---------------------------------------------------------------------------------------------
# Canonical form and record schema


def test_canonical_form_is_enforced(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, _ = journal
    lines = lines_of(data)
    renderings: list[Callable[[Any], bytes]] = [
        lambda r: json.dumps(r, separators=(",", ":"), ensure_ascii=False).encode(),  # key order
        lambda r: json.dumps(r, sort_keys=True, ensure_ascii=False).encode(),  # spaces
        lambda r: json.dumps(r, sort_keys=True, separators=(",", ":")).encode(),  # \u escapes
    ]
    for k in (1, 5, len(lines) - 1):
        rec = json.loads(lines[k])
        for render in renderings:
            raw = render(rec)
            if raw == lines[k].rstrip(b"\n"):
                continue  # this rendering happens to coincide (no non-ASCII in the line)
            path.write_bytes(b"".join([*lines[:k], raw + b"\n", *lines[k + 1:]]))
            err = bad_line(path)
            assert err.line == k + 1 and "canonical" in str(err), str(err)


def test_canonical_form_with_a_rebuilt_chain(tmp_path: Path) -> None:
    """Even with every ``prev`` recomputed, a non-canonical line is refused."""
    path = tmp_path / "j.jsonl"
    recs = as_records(sample_records())
    spaced = chain(recs, lambda r: json.dumps(r, sort_keys=True).encode())
    path.write_bytes(spaced)
    err = bad_line(path)
    assert err.line == 1 and "canonical" in str(err)
    # a number written another way: 1e2 == 100.0
    path.write_bytes(chain(recs[:1], lambda r: canonical_bytes(r).replace(
        b'"utc_ms":1700000000000', b'"utc_ms":1.7e12')))
    assert bad_line(path).line == 1


def test_nan_in_a_chained_line_is_a_journal_error(tmp_path: Path) -> None:
    # json.loads takes NaN; canonical JSON cannot hold it (this used to raise ValueError)
    path = tmp_path / "j.jsonl"
    recs = as_records(sample_records(end=None))
    recs[2]["readback_deg"] = float("nan")
    path.write_bytes(chain(recs, lambda r: json.dumps(
        r, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()))
    err = bad_line(path)
    assert err.line == 3 and "canonical" in str(err)


def test_unparseable_lines_are_journal_errors(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    good = chain(as_records(sample_records(end=None))[:2])
    for line in (b'{"a":1' + b"0" * 5000 + b"}",  # beyond int's digit limit: ValueError
                 b"[" * 100000,  # nesting deeper than the recursion limit: RecursionError
                 b"\xc3\x28", b'{"a":"\xff"}', b""):
        path.write_bytes(good + line + b"\n")
        err = bad_line(path)
        assert err.line == 3 and "not JSON" in str(err), str(err)


@pytest.mark.parametrize(("mutate", "line", "what"), [
    (lambda rs: rs[1].update(type="sample"), 2, "unknown record type"),
    (lambda rs: rs[1].pop("type"), 2, "unknown record type"),
    (lambda rs: rs[2].pop("channels"), 3, "position record lacks channels"),
    (lambda rs: rs[0].pop("utc_ms"), 1, "start record lacks utc_ms"),
    (lambda rs: rs.pop(0), 1, "first record must be 'start'"),
    (lambda rs: rs.insert(3, dict(rs[0])), 4, "a second 'start'"),
    (lambda rs: rs[-1].update(status="done"), None, "end status 'done'"),
    (lambda rs: rs[-1].update(status=["complete"]), None, "end status"),  # was a TypeError
    (lambda rs: rs[-1].update(status=None), None, "end status"),
    (lambda rs: rs.__setitem__(2, [1, 2]), 3, "expected a JSON object"),
    (lambda rs: rs.__setitem__(2, "position"), 3, "expected a JSON object"),
])
def test_record_schema(tmp_path: Path, mutate: Any, line: int | None, what: str) -> None:
    recs: list[Any] = as_records(sample_records())
    mutate(recs)

    prev, out = GENESIS, b""
    for seq, rec in enumerate(recs):
        raw = canonical_bytes({**rec, "seq": seq, "prev": prev} if isinstance(rec, dict) else rec)
        out += raw + b"\n"
        prev = sha256_hex(raw)
    path = tmp_path / "j.jsonl"
    path.write_bytes(out)
    err = bad_line(path)
    assert err.line == (len(recs) if line is None else line), str(err)
    assert what in str(err)


def test_seq_and_prev_are_checked(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    recs = as_records(sample_records(end=None))
    raw = [canonical_bytes({**r, "seq": i, "prev": GENESIS}) for i, r in enumerate(recs)]
    path.write_bytes(b"\n".join(raw) + b"\n")
    err = bad_line(path)
    assert err.line == 2 and "hash chain broken" in str(err)
    raw = [canonical_bytes({**r, "seq": 0, "prev": GENESIS}) for r in recs]
    path.write_bytes(b"\n".join(raw) + b"\n")
    assert bad_line(path).line == 2


# ---------------------------------------------------------------------------------------------
# The writer


def test_create_refuses_to_overwrite(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, _ = journal
    with pytest.raises(FileExistsError):
        JournalWriter.create(path, start_fields())
    assert path.read_bytes() == data


def test_create_writes_and_syncs_the_start_record(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    writer = JournalWriter.create(path, start_fields())
    # on disk before close: a crash right after create leaves a readable journal
    j = read_journal(path)
    assert list(j.records) == [{"type": "start", **start_fields()}] and j.end is None
    writer.close()
    writer.close()  # idempotent


def test_a_record_that_is_not_json_is_not_written(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    writer = JournalWriter.create(path, start_fields())
    before = path.read_bytes()
    for bad in (float("nan"), float("inf"), {1, 2}, b"bytes"):
        with pytest.raises((ValueError, TypeError)):
            writer.append("event", kind="x", device="d", message="m", t_s=bad)
    writer.sync()
    assert path.read_bytes() == before
    writer.append("event", kind="x", device="d", message="m", t_s=1.0)  # seq not advanced
    writer.close()
    assert [r["type"] for r in read_journal(path).records] == ["start", "event"]


def test_resume_cuts_a_torn_tail_and_continues_the_chain(
        journal: tuple[Path, bytes, list[Rec]]) -> None:
    path = journal[0]
    path.unlink()
    recs = sample_records(end=None)
    data = write(path, recs)
    torn = data + b'{"channels":{"X":[1'
    path.write_bytes(torn)
    writer, j = JournalWriter.resume(path)
    assert path.read_bytes() == data  # torn tail cut on disk
    assert list(j.records) == as_records(recs)
    assert j.last_hash == sha256_hex(data.split(b"\n")[-2])
    writer.append("event", kind="resume", device="harness", message="resumed", t_s=99.0)
    writer.append("run_end", run=1, t_s=100.0)
    writer.append("end", status="complete", t_s=100.0, utc_ms=1)
    writer.close()
    j2 = read_journal(path)
    assert list(j2.records)[:len(recs)] == as_records(recs)
    assert [r["type"] for r in j2.records[len(recs):]] == ["event", "run_end", "end"]
    new = json.loads(lines_of(path.read_bytes())[len(recs)])
    assert new["seq"] == len(recs) and new["prev"] == j.last_hash


def test_resume_without_a_torn_tail_leaves_the_file(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    data = write(path, sample_records(end=None))
    writer, _ = JournalWriter.resume(path)
    writer.close()
    assert path.read_bytes() == data


def test_resume_refuses_a_complete_run(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, recs = journal
    with pytest.raises(JournalError) as info:
        JournalWriter.resume(path)
    assert info.value.line == len(recs) and "complete" in str(info.value)
    assert path.read_bytes() == data
    path.write_bytes(data + b'{"ty')  # a torn tail after the end does not make it resumable
    with pytest.raises(JournalError):
        JournalWriter.resume(path)


@pytest.mark.parametrize("status", ["aborted", "error"])
def test_resume_after_an_aborted_end_needs_a_resume_event(tmp_path: Path, status: str) -> None:
    path = tmp_path / "j.jsonl"
    recs = sample_records(end=status)
    write(path, recs)
    assert read_journal(path).end == {"type": "end", **recs[-1][1]}
    writer, j = JournalWriter.resume(path)
    assert j.end is not None and j.end["status"] == status
    writer.append("run_start", run=2, mounting="A", t_s=0.0)  # not a resume event
    writer.close()
    err = bad_line(path)
    assert err.line == len(recs) + 1 and "resume" in str(err)
    # with the resume event first, the continued run verifies and can end complete
    path.unlink()
    write(path, recs)
    writer, _ = JournalWriter.resume(path)
    writer.append("event", kind="resume", device="harness", message="resumed", t_s=0.0)
    writer.append("run_start", run=2, mounting="A", t_s=0.0)
    writer.append("run_end", run=2, t_s=1.0)
    writer.append("end", status="complete", t_s=1.0, utc_ms=2)
    writer.close()
    j = read_journal(path)
    assert j.end is not None and j.end["status"] == "complete"
    assert j.completed_runs() == [0, 1, 2]
    with pytest.raises(JournalError):
        JournalWriter.resume(path)


def test_resume_refuses_a_broken_journal(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    data = write(path, sample_records(end=None))
    lines = lines_of(data)
    path.write_bytes(b"".join([lines[0], lines[2], *lines[3:]]))
    with pytest.raises(JournalError) as info:
        JournalWriter.resume(path)
    assert info.value.line == 2
    with pytest.raises(JournalError) as info:
        JournalWriter.resume(tmp_path / "missing.jsonl")
    assert info.value.line == 0


# ---------------------------------------------------------------------------------------------
# Fuzzing


@contextmanager
def tempdir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as d:
        yield Path(d)


JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=12)
FIELD_NAMES = st.text(max_size=8).filter(lambda k: k not in ("type", "seq", "prev"))


@st.composite
def record(draw: st.DrawFn, kind: str) -> Rec:
    fields = {name: draw(JSON) for name in sorted(RECORD_FIELDS[kind])}
    if kind == "end":
        fields["status"] = draw(st.sampled_from(sorted(END_STATUSES)))
    extra = draw(st.dictionaries(FIELD_NAMES, JSON, max_size=3))
    return kind, {**extra, **fields}


@st.composite
def journals(draw: st.DrawFn) -> list[Rec]:
    recs = [draw(record("start"))]
    middle = draw(st.lists(st.sampled_from(["run_start", "position", "event", "run_end"]),
                           max_size=8))
    recs += [draw(record(k)) for k in middle]
    if draw(st.booleans()):
        recs.append(draw(record("end")))
    return recs


@given(journals())
def test_fuzz_round_trip(recs: list[Rec]) -> None:
    with tempdir() as d:
        path = d / "j.jsonl"
        write(path, recs)
        j = read_journal(path)
        assert list(j.records) == as_records(recs)
        assert (j.end is not None) == (recs[-1][0] == "end")


@given(journals(), st.data())
def test_fuzz_truncation_at_any_byte(recs: list[Rec], data: st.DataObject) -> None:
    with tempdir() as d:
        path = d / "j.jsonl"
        full = write(path, recs)
        cut = data.draw(st.integers(0, len(full)), label="cut")
        path.write_bytes(full[:cut])
        complete = full[:cut].count(b"\n")  # whole lines kept
        at_boundary = cut == 0 or full[cut - 1:cut] == b"\n"
        for allow in (False, True):
            try:
                j = read_journal(path, allow_torn_tail=allow)
            except JournalError as err:
                if complete == 0:
                    assert err.line == 1  # empty, or its one line torn
                elif at_boundary:
                    raise AssertionError(f"a prefix of whole lines was refused: {err}") from None
                else:
                    assert not allow and err.line == complete + 1, str(err)
            else:
                assert complete > 0 and (at_boundary or allow)
                assert list(j.records) == as_records(recs)[:complete]
