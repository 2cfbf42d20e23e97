"""The live stream of a plate run and the operator protocol over a link: what a front end other
than the terminal (``harness serve``'s browser station) sees of ``harness accept`` and how it
answers its prompts. The plate run is the same; only the display and the operator differ.

The link is a pair of pipes inherited by the acceptance process (``harness accept --link-fds
R,W``). Each message is one line of UTF-8 JSON with a ``type``. From the acceptance (W):

- ``lot``: ``lot``, ``units`` (plate order), ``product``, ``spec_sha256``, ``operator``,
  ``runs`` (total, held-out runs included), ``resume``;
- ``journal``: ``unit``, ``record`` (the record's type) and its fields, as they are written and
  fsynced (``run_start``, ``position`` with each channel's ``mean``/``std``/``n``/``saturated``
  but not its codes, ``run_end``, ``event``, ``end``);
- ``progress``: ``run``, ``runs``, ``position``, ``positions``, ``angle_deg``, ``mounting``,
  ``elapsed_s`` and ``remaining_s`` (the time-to-go of :mod:`harness.station.progress`: it never
  goes up; null without a plan model and before the first position);
- ``ask``: ``n`` (1, 2, …) and ``prompt`` (``id``, ``text``, ``params``, ``expect``), answered by
  an ``answer`` line with the same ``n`` on R; ``tell``: ``text``;
- ``sealed``: ``units``, one per unit: ``unit``, ``verdict``, ``reason``, ``passport`` (the file
  name in the lot folder, or null when none could be written).

The acceptance never waits on the link except for an answer, and never fails because of it: a
write to a closed link is dropped (the run goes on), and a link closed while a prompt waits is
the operator's abort (:class:`~drivers.errors.OperatorAbort`), as the end of a terminal's input
is. So a front end that crashes or is closed cannot stop, corrupt or hide a run: the journals
and passports are written exactly as without it.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import threading
from collections.abc import Callable, Mapping
from typing import Any

from drivers.base import Operator, Prompt
from drivers.errors import OperatorAbort
from harness.core.errors import InputError
from harness.station.acquisition import Progress
from harness.station.progress import TimeToGo

#: The journal record types a front end is sent (the others carry nothing it shows).
STREAMED = frozenset({"run_start", "position", "run_end", "event", "end"})

JournalTap = Callable[[str, Mapping[str, Any]], None]


def parse_link_fds(text: str) -> tuple[int, int]:
    """``"R,W"`` → the two file descriptors; anything else is one line naming the option."""
    parts = text.split(",")
    try:
        r, w = (int(p) for p in parts)
    except ValueError:
        raise InputError(f"--link-fds {text!r}: expected two file descriptors, R,W") from None
    if r < 0 or w < 0:
        raise InputError(f"--link-fds {text!r}: expected two file descriptors, R,W")
    for fd in (r, w):
        try:
            os.fstat(fd)
        except OSError:
            raise InputError(f"--link-fds {text!r}: descriptor {fd} is not open") from None
    return r, w


def compact_record(kind: str, fields: Mapping[str, Any]) -> dict[str, Any]:
    """A journal record as streamed: a position's channels without their raw codes."""
    out = {k: v for k, v in fields.items() if k != "channels"}
    if "channels" in fields:
        out["channels"] = {axis: {k: rec.get(k) for k in ("mean", "std", "n", "saturated")}
                           for axis, rec in fields["channels"].items()}
    return out


class Link:
    """The acceptance's end of the link: :meth:`send` never raises or blocks for long, and
    :meth:`ask` waits for the answer with the same number. Thread-safe."""

    def __init__(self, read_fd: int, write_fd: int) -> None:
        self._out = os.fdopen(write_fd, "w", encoding="utf-8", buffering=1, closefd=True)
        self._in = os.fdopen(read_fd, "r", encoding="utf-8", closefd=True)
        self._lock = threading.Lock()
        self._dead = False
        self._n = 0
        self._answers: queue.Queue[tuple[int, str] | None] = queue.Queue()
        self._ttg = TimeToGo()
        threading.Thread(target=self._read, name="operator-link", daemon=True).start()

    @classmethod
    def from_option(cls, text: str) -> Link:
        return cls(*parse_link_fds(text))

    def send(self, type_: str, **fields: Any) -> None:
        line = json.dumps({"type": type_, **fields}, allow_nan=False, default=str,
                          separators=(",", ":"))
        with self._lock:
            if self._dead:
                return
            try:
                self._out.write(line + "\n")
            except (OSError, ValueError):  # the front end is gone: the run is not its
                self._dead = True

    def _read(self) -> None:
        try:
            for line in self._in:
                try:
                    msg = json.loads(line)
                    if msg.get("type") == "answer":
                        self._answers.put((int(msg["n"]), str(msg["answer"])))
                except (ValueError, KeyError, TypeError, AttributeError):
                    continue  # a malformed line is no answer
        except (OSError, ValueError):
            pass
        self._answers.put(None)  # closed: every wait ends as an abort

    def ask(self, prompt: Prompt) -> str:
        with self._lock:
            self._n += 1
            n = self._n
        self.send("ask", n=n, prompt={"id": prompt.id, "text": prompt.text,
                                      "params": dict(prompt.params), "expect": prompt.expect})
        while True:
            try:
                got = self._answers.get(timeout=0.5)  # short waits: Ctrl-C is still served
            except queue.Empty:
                continue
            if got is None:
                self._answers.put(None)
                raise OperatorAbort("the operator station closed the link")
            if got[0] == n:
                return got[1]

    def progress(self, p: Progress) -> None:
        self._ttg = self._ttg.update(p)
        remaining = self._ttg.remaining_s
        self.send("progress", run=p.run, runs=p.runs, position=p.position,
                  positions=p.positions, angle_deg=p.angle_deg, mounting=p.mounting,
                  elapsed_s=p.elapsed_s,
                  remaining_s=remaining if remaining != float("inf") else None)

    def tap(self, unit: str) -> JournalTap:
        """The journal observer of ``unit``'s writer."""
        def observe(kind: str, fields: Mapping[str, Any]) -> None:
            if kind in STREAMED:
                self.send("journal", **{**compact_record(kind, fields), "unit": unit,
                                        "record": kind})
        return observe

    def close(self) -> None:
        with self._lock:
            self._dead = True
            with contextlib.suppress(OSError):
                self._out.close()


class LinkOperator(Operator):
    """The operator at the other end of a :class:`Link` (a person at the browser station)."""

    def __init__(self, link: Link) -> None:
        self._link = link

    def ask(self, prompt: Prompt) -> str:
        return self._link.ask(prompt)

    def tell(self, text: str) -> None:
        self._link.send("tell", text=text)
