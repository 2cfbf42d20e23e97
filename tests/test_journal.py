"""The hash-chained, signed JSONL journal: round trips, the chain against every kind of tampering
(the error names the first bad line), signatures at every sync, torn and unsigned tails,
resume, one writer at a time, canonical form, means recomputed from the codes, and fuzzing."""

from __future__ import annotations

import base64
import itertools
import json
import os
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
    JournalBusy,
    JournalError,
    JournalWriter,
    head_message,
    parse_journal,
    read_journal,
)
from harness.station.keys import Signer
from harness.station.verify import check_journal_signatures
from tests.journal_helpers import channel, new_signer, start_fields, trust_of

Rec = tuple[str, dict[str, Any]]

#: One key for the whole module (a key per Hypothesis example would only cost time).
SIGNER = new_signer()
TRUST = trust_of(SIGNER)


def sample_records(runs: int = 2, positions: int = 3, end: str | None = "complete",
                   signer: Signer = SIGNER) -> list[Rec]:
    recs: list[Rec] = [("start", start_fields(signer))]
    t = 0.0
    for run in range(runs):
        recs.append(("run_start", {"run": run, "mounting": "A", "t_s": t}))
        for i in range(positions):
            t += 3.5
            recs.append(("position", {
                "run": run, "index": i, "commanded_deg": 45.0 * i, "readback_deg": 45.0 * i + 1e-4,
                "t_s": t, "channels": {"X": channel([12000 + i, 12001 + i, 12003]),
                                       "Y": channel([-3 - i, 4], saturated=False)}}))
        if run == 0:
            recs.append(("event", {"kind": "retry", "device": "zaber-ascii",
                                   "message": "reply timeout, résumé ✓", "t_s": t}))
        recs.append(("run_end", {"run": run, "t_s": t}))
    if end is not None:
        recs.append(("end", {"status": end, "t_s": t, "utc_ms": 1_700_000_001_000}))
    return recs


def write(path: Path, recs: Sequence[Rec], signer: Signer = SIGNER) -> bytes:
    """Write ``recs`` as the acquisition does: a sync after every position and run end (and
    at close)."""
    writer = JournalWriter.create(path, recs[0][1], signer)
    for kind, fields in recs[1:]:
        writer.append(kind, **fields)
        if kind in ("position", "run_end"):
            writer.sync()
    writer.close()
    return path.read_bytes()


def as_records(recs: Sequence[Rec]) -> list[dict[str, Any]]:
    return [{"type": k, **f} for k, f in recs]


def lines_of(data: bytes) -> list[bytes]:
    """The lines of a journal, each with its newline."""
    return data.splitlines(keepends=True)


def kinds_of(data: bytes) -> list[str]:
    """The record type of each whole line."""
    return [json.loads(line)["type"] for line in lines_of(data) if line.endswith(b"\n")]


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


def chain(records: Sequence[dict[str, Any]], dump: Any = canonical_bytes, *,
          seq: int = 0, prev: str = GENESIS) -> bytes:
    """Lines with correct ``seq``/``prev`` whatever their bytes (``dump`` renders a record),
    from ``seq``/``prev`` on (to continue a journal)."""
    out = b""
    for n, rec in enumerate(records, start=seq):
        raw = dump({**rec, "seq": n, "prev": prev})
        out += raw + b"\n"
        prev = sha256_hex(raw)
    return out


def continued(data: bytes, records: Sequence[dict[str, Any]]) -> bytes:
    """``data`` with ``records`` appended, chained but not signed: what a run killed after its
    buffer reached the disk and before its next sync leaves."""
    j = parse_journal("j", data)
    return data + chain(records, seq=len(j.records) + len(j.signatures), prev=j.last_hash)


# ---------------------------------------------------------------------------------------------
# Round trip and the chain's form


def test_round_trip(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, recs = journal
    j = read_journal(path)
    assert isinstance(j, Journal) and j.path == str(path)
    assert list(j.records) == as_records(recs)
    assert j.start == {"type": "start", **start_fields(SIGNER)}
    assert j.end is not None and j.end["status"] == "complete"
    assert j.completed_runs() == [0, 1]
    assert [r["index"] for r in j.of_type("position")] == [0, 1, 2, 0, 1, 2]
    lines = data.split(b"\n")
    assert lines[-1] == b""
    assert j.last_hash == sha256_hex(lines[-2])
    # signed at create, at every position and run end, and at close; nothing after the last
    assert len(j.signatures) == 1 + 6 + 2 + 1
    assert j.unsigned == 0 and j.signed_bytes == len(data)
    assert check_journal_signatures(j, TRUST) == []


def test_every_line_is_canonical_and_chained(journal: tuple[Path, bytes, list[Rec]]) -> None:
    _, data, recs = journal
    prev = GENESIS
    lines = data.split(b"\n")[:-1]
    assert [k for k in kinds_of(data) if k != "sig"] == [k for k, _ in recs]
    for seq, raw in enumerate(lines):
        rec = json.loads(raw)
        assert rec["seq"] == seq and rec["prev"] == prev
        assert canonical_bytes(rec) == raw
        prev = sha256_hex(raw)
    assert "résumé ✓".encode() in data  # UTF-8, not \u escapes


def test_each_signature_signs_the_hash_of_the_line_before(
        journal: tuple[Path, bytes, list[Rec]]) -> None:
    _, data, _ = journal
    lines = data.split(b"\n")[:-1]
    public = SIGNER.private.public_key()
    sigs = 0
    for before, raw in itertools.pairwise(lines):
        rec = json.loads(raw)
        if rec["type"] != "sig":
            continue
        sigs += 1
        assert rec["key_id"] == SIGNER.key_id and rec["prev"] == sha256_hex(before)
        assert rec["heads"] == [sha256_hex(before)]  # one journal: its own head alone
        public.verify(base64.b64decode(rec["signature"]),
                      head_message(rec["heads"]))  # raises when it does not verify
    assert sigs == len(read_journal(journal[0]).signatures)
    # the journal's own key is the one that counts: under another, no signature verifies
    other = trust_of(new_signer())
    assert check_journal_signatures(read_journal(journal[0]), other) != []


def test_a_record_is_never_durable_unsigned(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """At every fdatasync the file ends with a ``sig`` record covering every record so far."""
    path = tmp_path / "j.jsonl"
    synced: list[bytes] = []
    real = os.fdatasync

    def check_then_sync(fd: int) -> None:
        synced.append(path.read_bytes())
        real(fd)

    monkeypatch.setattr(os, "fdatasync", check_then_sync)
    recs = sample_records()
    data = write(path, recs)
    assert synced and synced[-1] == data
    for state in synced:
        assert kinds_of(state)[-1] == "sig", state[-200:]
        j = parse_journal("j", state)
        assert j.unsigned == 0 and j.signed_bytes == len(state)
    # one sync per position and run end, the start's and the close's, and no more
    assert len(synced) == 1 + 6 + 2 + 1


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
            # the last line (the close's signature) gone is a valid prefix, but its end record
            # is no longer signed: verify says so, and --resume would drop it
            j = read_journal(path)
            assert list(j.records) == as_records(recs) and j.unsigned == 1
            assert "not signed" in check_journal_signatures(j, TRUST)[0]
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
        assert len(read_journal(path, allow_torn_tail=True).records) == len(kinds_of(data)) \
            - kinds_of(data).count("sig")


def test_appending_a_copy_of_the_last_line(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, _ = journal
    lines = lines_of(data)
    path.write_bytes(data + lines[-1])  # the close's signature, again
    err = bad_line(path)
    assert err.line == len(lines) + 1 and "seq" in str(err)


def test_appending_a_chained_record_after_a_complete_end(
        journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, _ = journal
    note = {"type": "event", "kind": "note", "device": "d", "message": "m", "t_s": 0.0}
    path.write_bytes(continued(data, [note]))
    err = bad_line(path)
    assert err.line == len(lines_of(data)) + 1 and "after the 'end'" in str(err)
    # only signatures may follow the end
    sig = {"type": "sig", "key_id": SIGNER.key_id, "signature": "AAAA",
           "heads": [sha256_hex(lines_of(data)[-1].rstrip(b"\n"))]}
    path.write_bytes(continued(data, [sig, note]))
    assert bad_line(path).line == len(lines_of(data)) + 2


def test_a_truncated_last_line_is_torn(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    recs = sample_records(end=None)
    data = write(path, recs)
    n = len(lines_of(data))
    # the last line is the run end's signature (the close had nothing left to sign)
    assert kinds_of(data)[-2:] == ["run_end", "sig"]
    for cut in (1, 2, 10, len(lines_of(data)[-1]) - 1):
        path.write_bytes(data[:-cut])
        err = bad_line(path)
        assert err.line == n and "incomplete" in str(err)
        j = read_journal(path, allow_torn_tail=True)
        # the torn line was the signature: every record reads, the last one unsigned
        assert list(j.records) == as_records(recs) and j.unsigned == 1
        assert j.signed_bytes == len(b"".join(lines_of(data)[:-2]))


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
        # the last line is the close's signature: the chain ends there, but an edit of it
        # (its key id or signature) no longer verifies
        assert line == n - 1, f"edit of line {line + 1} of {n} went unnoticed"
        assert json.loads(lines[-1])["type"] == "sig"
        assert check_journal_signatures(j, TRUST) != [], "an edited signature verified"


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
    k = kinds_of(data).index("position")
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
    kinds = kinds_of(data)
    for k in (0, kinds.index("sig"), kinds.index("position"), len(lines) - 2):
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
    (lambda rs: rs[0].pop("spec"), 1, "start record lacks spec"),
    (lambda rs: rs[0].pop("signing"), 1, "start record lacks signing"),
    (lambda rs: rs[0].pop("attempt"), 1, "start record lacks attempt"),
    # a position's channels keep their codes, and the statistics are the codes'
    (lambda rs: rs[2].update(channels=[]), 3, "channels: expected an object"),
    (lambda rs: rs[2]["channels"].update(X=5), 3, "channel X: codes: expected a list"),
    (lambda rs: rs[2]["channels"]["X"].pop("codes"), 3, "channel X: codes: expected a list"),
    (lambda rs: rs[2]["channels"]["X"].update(codes=[]), 3, "channel X: codes: expected"),
    (lambda rs: rs[2]["channels"]["Y"].update(codes=["1", 2]), 3, "channel Y: codes: expect"),
    (lambda rs: rs[2]["channels"]["X"].update(codes=[True, 1, 2]), 3, "channel X: codes"),
    # a code that no ADC gives: a float, or one whose square overflows a float
    (lambda rs: rs[2]["channels"]["X"].update(codes=[1.5, 2]), 3, "channel X: codes: expected"),
    (lambda rs: rs[2]["channels"]["X"].update(codes=[10**200, 1]), 3, "channel X: codes"),
    (lambda rs: rs[2]["channels"]["X"].update(n=4), 3, "channel X: n does not match"),
    (lambda rs: rs[2]["channels"]["X"].update(n=3.0), 3, "channel X: n does not match"),
    (lambda rs: rs[2]["channels"]["X"].pop("n"), 3, "channel X: n does not match"),
    (lambda rs: rs[4]["channels"]["X"].update(mean=rs[4]["channels"]["X"]["mean"] + 1e-9), 5,
     "channel X: mean or std does not match its codes"),
    (lambda rs: rs[3]["channels"]["Y"].update(std=0.0), 4,
     "channel Y: mean or std does not match its codes"),
    (lambda rs: rs[3]["channels"]["Y"].pop("mean"), 4, "channel Y: mean or std does not"),
    (lambda rs: rs[3]["channels"]["X"].update(codes=[12000, 12001, 12004]), 4,
     "channel X: mean or std does not match its codes"),  # a code edited, the mean kept
    # a sig record must have its fields, as strings
    (lambda rs: rs.insert(1, {"type": "sig", "key_id": "k", "heads": []}), 2,
     "sig record lacks signature"),
    (lambda rs: rs.insert(1, {"type": "sig", "signature": "AA==", "heads": []}), 2,
     "sig record lacks key"),
    (lambda rs: rs.insert(1, {"type": "sig", "key_id": "k", "signature": "AA=="}), 2,
     "sig record lacks heads"),
    (lambda rs: rs.insert(1, {"type": "sig", "key_id": "k", "signature": 5, "heads": []}), 2,
     "malformed 'sig' record"),
    (lambda rs: rs.insert(3, {"type": "sig", "key_id": None, "signature": "AA==",
                              "heads": []}), 4, "malformed 'sig' record"),
    (lambda rs: rs.insert(0, {"type": "sig", "key_id": "k", "signature": "AA==",
                              "heads": []}), 1, "first record must be 'start'"),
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
        JournalWriter.create(path, start_fields(SIGNER), SIGNER)
    assert path.read_bytes() == data


def test_create_writes_signs_and_syncs_the_start_record(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    writer = JournalWriter.create(path, start_fields(SIGNER), SIGNER)
    # on disk, signed, before close: a crash right after create leaves a journal that verifies
    j = read_journal(path)
    assert list(j.records) == [{"type": "start", **start_fields(SIGNER)}] and j.end is None
    assert kinds_of(path.read_bytes()) == ["start", "sig"] and j.unsigned == 0
    assert check_journal_signatures(j, TRUST) == []
    writer.close()
    writer.close()  # idempotent
    assert kinds_of(path.read_bytes()) == ["start", "sig"]  # nothing new to sign at close


def test_a_record_that_is_not_json_is_not_written(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    writer = JournalWriter.create(path, start_fields(SIGNER), SIGNER)
    before = path.read_bytes()
    for bad in (float("nan"), float("inf"), {1, 2}, b"bytes"):
        with pytest.raises((ValueError, TypeError)):
            writer.append("event", kind="x", device="d", message="m", t_s=bad)
    writer.sync()
    assert path.read_bytes() == before  # nothing appended, so nothing signed either
    writer.append("event", kind="x", device="d", message="m", t_s=1.0)  # seq not advanced
    writer.close()
    j = read_journal(path)
    assert [r["type"] for r in j.records] == ["start", "event"]
    assert kinds_of(path.read_bytes()) == ["start", "sig", "event", "sig"]
    assert check_journal_signatures(j, TRUST) == []


def test_a_second_writer_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    first = JournalWriter.create(path, start_fields(SIGNER), SIGNER)
    first.append("run_start", run=0, mounting="A", t_s=0.0)
    first.sync()
    before = path.read_bytes()
    with pytest.raises(JournalBusy) as info:
        JournalWriter.resume(path, SIGNER)
    assert isinstance(info.value, HarnessError) and str(path) in str(info.value)
    assert path.read_bytes() == before  # the refused writer touched nothing
    first.append("run_end", run=0, t_s=1.0)  # the first one still writes
    first.close()
    # once the first writer has closed (its lock gone with it), the journal can be continued
    second, j = JournalWriter.resume(path, SIGNER)
    assert j.completed_runs() == [0]
    with pytest.raises(JournalBusy):
        JournalWriter.resume(path, SIGNER)
    second.close()


def test_resume_cuts_a_torn_tail_and_continues_the_chain(
        journal: tuple[Path, bytes, list[Rec]]) -> None:
    path = journal[0]
    path.unlink()
    recs = sample_records(end=None)
    data = write(path, recs)
    torn = data + b'{"channels":{"X":[1'
    path.write_bytes(torn)
    writer, j = JournalWriter.resume(path, SIGNER)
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
    new = json.loads(lines_of(path.read_bytes())[len(lines_of(data))])
    assert new["seq"] == len(lines_of(data)) and new["prev"] == j.last_hash
    assert j2.unsigned == 0 and check_journal_signatures(j2, TRUST) == []


def test_resume_drops_the_records_after_the_last_signature(tmp_path: Path) -> None:
    """A run killed after its buffer reached the disk but before it signed: the unsigned
    records (and a torn line after them) are cut, never continued as if signed."""
    path = tmp_path / "j.jsonl"
    recs = sample_records(end=None)
    data = write(path, recs)
    extra = [{"type": "run_start", "run": 2, "mounting": "A", "t_s": 30.0},
             {"type": "position", "run": 2, "index": 0, "commanded_deg": 0.0,
              "readback_deg": 0.0, "t_s": 31.0, "channels": {"X": channel([1, 2])}}]
    killed = continued(data, extra)
    for tail in (b"", b'{"type":"posi'):
        path.write_bytes(killed + tail)
        j = read_journal(path, allow_torn_tail=True)
        assert j.unsigned == 2 and list(j.records)[-2:] == extra
        # such a journal does not verify: its last records are not signed
        assert "last 2 records are not signed" in check_journal_signatures(j, TRUST)[0]
        writer, resumed = JournalWriter.resume(path, SIGNER)
        assert path.read_bytes() == data  # cut back to the last signature, on disk
        assert list(resumed.records) == as_records(recs) and resumed.unsigned == 0
        assert resumed.completed_runs() == [0, 1]
        writer.append("event", kind="resume", device="harness", message="resumed", t_s=40.0)
        writer.close()
        after = read_journal(path)
        assert after.records[-1]["kind"] == "resume" and after.unsigned == 0
        assert check_journal_signatures(after, TRUST) == []
        path.unlink()
        write(path, recs)


def test_resume_without_a_torn_tail_leaves_the_file(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    data = write(path, sample_records(end=None))
    writer, _ = JournalWriter.resume(path, SIGNER)
    writer.close()
    assert path.read_bytes() == data


@pytest.mark.parametrize("tail", [b"", b'{"ty'])
def test_resume_with_another_key_is_refused(tmp_path: Path, tail: bytes) -> None:
    path = tmp_path / "j.jsonl"
    data = write(path, sample_records(end=None)) + tail
    path.write_bytes(data)
    other = new_signer()
    with pytest.raises(JournalError) as info:
        JournalWriter.resume(path, other)
    assert info.value.line == 1
    assert SIGNER.key_id in str(info.value) and other.key_id in str(info.value)
    assert path.read_bytes() == data  # not even the torn tail was cut
    assert other.count == 0  # and nothing was signed with the other key
    writer, _ = JournalWriter.resume(path, SIGNER)  # its own key continues it
    writer.close()


@pytest.mark.parametrize("signing", [{}, {"key_id": None}, "ed25519:0123456789abcdef", None])
def test_resume_of_a_journal_without_a_signing_key_is_refused(tmp_path: Path,
                                                              signing: Any) -> None:
    path = tmp_path / "j.jsonl"
    recs = sample_records(end=None)
    recs[0][1]["signing"] = signing  # signed by this key, but the start names none
    write(path, recs)
    with pytest.raises(JournalError) as info:
        JournalWriter.resume(path, SIGNER)
    assert info.value.line == 1 and SIGNER.key_id in str(info.value)


def test_resume_refuses_a_complete_run(journal: tuple[Path, bytes, list[Rec]]) -> None:
    path, data, recs = journal
    with pytest.raises(JournalError) as info:
        JournalWriter.resume(path, SIGNER)
    assert info.value.line == len(recs) and "complete" in str(info.value)
    assert path.read_bytes() == data
    path.write_bytes(data + b'{"ty')  # a torn tail after the end does not make it resumable
    with pytest.raises(JournalError):
        JournalWriter.resume(path, SIGNER)


def test_resume_after_a_kill_while_the_end_was_being_signed(tmp_path: Path) -> None:
    """Killed while the close wrote the complete run's end record and its signature: the end
    is not signed, so it is one of the records ``resume`` drops, and the journal continues
    from the signature of its last run end."""
    path = tmp_path / "j.jsonl"
    recs = sample_records()
    data = write(path, recs)
    assert kinds_of(data)[-2:] == ["end", "sig"]
    last = lines_of(data)[-1]
    for cut in (len(last), len(last) // 2):  # the signature line missing, or torn
        path.write_bytes(data[:-cut])
        j = read_journal(path, allow_torn_tail=True)
        assert j.end is not None and j.unsigned == 1
        writer, resumed = JournalWriter.resume(path, SIGNER)
        assert resumed.end is None and resumed.completed_runs() == [0, 1]
        writer.close()
        assert path.read_bytes() == b"".join(lines_of(data)[:-2])
        path.write_bytes(data)


@pytest.mark.parametrize("status", ["aborted", "error"])
def test_resume_after_an_aborted_end_needs_a_resume_event(tmp_path: Path, status: str) -> None:
    path = tmp_path / "j.jsonl"
    recs = sample_records(end=status)
    data = write(path, recs)
    assert read_journal(path).end == {"type": "end", **recs[-1][1]}
    writer, j = JournalWriter.resume(path, SIGNER)
    assert j.end is not None and j.end["status"] == status
    writer.append("run_start", run=2, mounting="A", t_s=0.0)  # not a resume event
    writer.close()
    err = bad_line(path)
    assert err.line == len(lines_of(data)) + 1 and "resume" in str(err)
    # with the resume event first, the continued run verifies and can end complete
    path.unlink()
    write(path, recs)
    writer, _ = JournalWriter.resume(path, SIGNER)
    writer.append("event", kind="resume", device="harness", message="resumed", t_s=0.0)
    writer.append("run_start", run=2, mounting="A", t_s=0.0)
    writer.append("run_end", run=2, t_s=1.0)
    writer.append("end", status="complete", t_s=1.0, utc_ms=2)
    writer.close()
    j = read_journal(path)
    assert j.end is not None and j.end["status"] == "complete"
    assert j.completed_runs() == [0, 1, 2]
    assert check_journal_signatures(j, TRUST) == []
    with pytest.raises(JournalError):
        JournalWriter.resume(path, SIGNER)


def test_resume_refuses_a_broken_journal(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    data = write(path, sample_records(end=None))
    lines = lines_of(data)
    path.write_bytes(b"".join([lines[0], lines[2], *lines[3:]]))
    with pytest.raises(JournalError) as info:
        JournalWriter.resume(path, SIGNER)
    assert info.value.line == 2
    with pytest.raises(FileNotFoundError):
        JournalWriter.resume(tmp_path / "missing.jsonl", SIGNER)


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
CODES = st.lists(st.integers(-32768, 32767), min_size=1, max_size=6)
CHANNELS = st.dictionaries(st.text(max_size=3), CODES.map(channel), max_size=3)


@st.composite
def record(draw: st.DrawFn, kind: str) -> Rec:
    fields = {name: draw(JSON) for name in sorted(RECORD_FIELDS[kind])}
    if kind == "end":
        fields["status"] = draw(st.sampled_from(sorted(END_STATUSES)))
    if kind == "position":  # the journal recomputes the means: they must be the codes'
        fields["channels"] = draw(CHANNELS)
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
        assert j.unsigned == 0 and j.signatures
        public = SIGNER.private.public_key()
        for sig in j.signatures:  # raises when one does not verify
            public.verify(base64.b64decode(sig.signature), head_message(sig.heads))


@given(journals(), st.data())
def test_fuzz_truncation_at_any_byte(recs: list[Rec], data: st.DataObject) -> None:
    with tempdir() as d:
        path = d / "j.jsonl"
        full = write(path, recs)
        cut = data.draw(st.integers(0, len(full)), label="cut")
        path.write_bytes(full[:cut])
        complete = full[:cut].count(b"\n")  # whole lines kept
        kinds = kinds_of(full)
        kept = len([k for k in kinds[:complete] if k != "sig"])  # records in them
        at_boundary = cut == 0 or full[cut - 1:cut] == b"\n"
        # the close's signature torn after a complete end: what read_journal should make of it
        # is open (test_resume_after_a_kill_while_the_end_was_being_signed holds what resume
        # must do); every other cut is decided here
        torn_end_sig = not at_boundary and kinds[complete - 1:complete] == ["end"] and \
            recs[-1][1]["status"] == "complete"
        for allow in (False, True):
            try:
                j = read_journal(path, allow_torn_tail=allow)
            except JournalError as err:
                if complete == 0:
                    assert err.line == 1  # empty, or its one line torn
                elif at_boundary:
                    raise AssertionError(f"a prefix of whole lines was refused: {err}") from None
                elif allow and torn_end_sig:
                    assert err.line == complete + 1, str(err)
                else:
                    assert not allow and err.line == complete + 1, str(err)
            else:
                assert complete > 0 and (at_boundary or allow)
                assert list(j.records) == as_records(recs)[:kept]
                # a record is signed only by a whole sig line after it
                whole = kinds[:complete]
                last_sig = max((i for i, k in enumerate(whole) if k == "sig"), default=-1)
                signed = len([k for k in whole[:last_sig + 1] if k != "sig"])
                assert j.unsigned == kept - signed


def test_one_signature_covers_a_plate_s_journals_and_each_verifies_alone(
        tmp_path: Path) -> None:
    from harness.station.journal import sync_plate

    signer = new_signer()
    writers = [JournalWriter.create(tmp_path / f"U{i}.journal.jsonl", start_fields(signer, f"U{i}"),
                                    signer) for i in range(3)]
    before = signer.count
    for i, w in enumerate(writers):
        w.append("run_start", run=0, mounting="A", t_s=float(i))
    heads = [w.pending_head for w in writers]
    sync_plate(writers)
    assert signer.count == before + 1  # one signature for the three journals
    lasts = [json.loads(lines_of((tmp_path / f"U{i}.journal.jsonl").read_bytes())[-1])
             for i in range(3)]
    assert all(x["type"] == "sig" and x["heads"] == heads for x in lasts)
    assert len({x["signature"] for x in lasts}) == 1
    assert all(w.pending_head is None for w in writers)
    sync_plate(writers)  # nothing new: no signature, no record
    assert signer.count == before + 1
    for w in writers:
        w.close()
    for i in range(3):
        journal = read_journal(tmp_path / f"U{i}.journal.jsonl")
        assert check_journal_signatures(journal, trust_of(signer)) == []
    # a sig record whose heads leave out its own journal's head signs nothing of it
    path = tmp_path / "U0.journal.jsonl"
    lines = lines_of(path.read_bytes())
    rec = json.loads(lines[-1])
    rec["heads"] = [h for h in rec["heads"] if h != rec["prev"]] + ["0" * 64]
    path.write_bytes(b"".join([*lines[:-1], canonical_bytes(rec) + b"\n"]))
    problems = check_journal_signatures(read_journal(path), trust_of(signer))
    assert problems and "does not verify" in problems[0]
