"""Shared parts of the operator station's tests: a short manual-stage plan, a ``harness serve``
process on a free loopback port, the operator script that answers as the page's operator does,
and the numbers two passports must share."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

#: 31 positions (the simulated spec's convergence check needs 30 per run), 2 runs: 62 prompts
#: on the manual stage, every one answered with the angle the prompt names.
ANGLES_DEG = [float(a) for a in range(0, 91, 3)]
RUNS = 2


def write_plan(folder: Path) -> Path:
    path = folder / "short-plan.toml"
    path.write_text(f"[plan]\nkind = \"list\"\nangles_deg = {ANGLES_DEG}\nsamples = 8\n"
                    "settle_s = 1.0\n\n[axis]\ndata_rate_sps = 8\n", encoding="utf-8")
    return path


def answer_for(prompt: dict[str, Any]) -> str:
    """What the test's operator answers: the angle the prompt names, read back exactly (the
    simulated fixture is set to it), or ok."""
    if prompt["expect"] == "confirm":
        return "ok"
    return repr(float(prompt["params"].get("deg", 0.0)))


def write_script(folder: Path) -> Path:
    """The same answers as an operator script for ``harness accept``."""
    answers = {f"set_angle deg={a!r}": repr(a) for a in ANGLES_DEG}
    answers["home"] = "0.0"
    path = folder / "answers.json"
    path.write_text(json.dumps({"answers": answers}), encoding="utf-8")
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Served:
    proc: subprocess.Popen[bytes]
    url: str
    reports: Path

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"Content-Type": "application/json"},
                            timeout=10.0)


def serve_argv(reports: Path, plan: Path, port: int, *extra: str, stage: str = "manual"
               ) -> list[str]:
    return [sys.executable, "-m", "harness.cli", "serve", "--sim", "--sim-stage", stage,
            "--sim-plan", str(plan), "--runs", str(RUNS), "--reports-dir", str(reports),
            "--port", str(port), "--sim-seed", "7", *extra]


@contextlib.contextmanager
def serving(reports: Path, plan: Path, *extra: str, host: str = "127.0.0.1",
            stage: str = "manual") -> Iterator[Served]:
    """``harness serve --sim`` (manual stage unless ``stage``) in a process of its own until
    the block ends."""
    port = free_port()
    argv = serve_argv(reports, plan, port, *extra, stage=stage)
    if host != "127.0.0.1":
        argv += ["--host", host]
    log = open(reports / "serve.out", "ab")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(argv, stdout=log, stderr=log, env={**os.environ})
    url = f"http://{'127.0.0.1' if host == '0.0.0.0' else host}:{port}"
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                httpx.get(url + "/api/state", timeout=1.0)
                break
            except httpx.HTTPError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("harness serve did not come up: "
                                       + (reports / "serve.out").read_text()) from None
                time.sleep(0.1)
        yield Served(proc, url, reports)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()


def wait_for(client: httpx.Client, predicate: Any, timeout_s: float = 90.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        state: dict[str, Any] = client.get("/api/state").json()
        if predicate(state):
            return state
        if time.monotonic() > deadline:
            raise AssertionError(f"state not reached: {json.dumps(state)[:2000]}")
        time.sleep(0.02)


def answer_prompts(client: httpx.Client, *, stop_after: int | None = None) -> dict[str, Any]:
    """Answer every prompt as the page's operator would until the lot is done (or, with
    ``stop_after``, until that many were answered and the next is asked); the last state."""
    answered = 0
    while True:
        state = wait_for(client, lambda s: s["prompt"] is not None
                         or (s["lot"] is not None and s["lot"]["state"] == "done"))
        if state["prompt"] is None:
            return state
        if stop_after is not None and answered >= stop_after:
            return state
        r = client.post("/api/answer", json={"n": state["prompt"]["n"],
                                             "answer": answer_for(state["prompt"])})
        assert r.status_code == 200, r.text
        answered += 1


def numbers(doc: dict[str, Any]) -> dict[str, Any]:
    """What two passports of the same units, seed and answers share: the verdict, the checks
    and every number of every axis (lot names, times and signatures differ)."""
    axes = {}
    for name, axis in doc["axes"].items():
        axes[name] = {k: axis[k] for k in ("runs", "pooled", "checks") if k in axis}
    return {"unit": doc["unit"], "verdict": doc["verdict"], "axes": axes,
            "operator": doc["station"]["operator"]}


def passports(folder: Path, units: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Each unit's latest passport in a lot folder (a resumed one when there is one)."""
    out = {}
    for u in units:
        found = sorted(folder.glob(f"{u}*.passport.json"), key=lambda p: p.stat().st_mtime)
        out[u] = json.loads(found[-1].read_text(encoding="utf-8"))
    return out
