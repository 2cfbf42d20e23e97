"""Benchmark: what signing costs the simulated acceptance, and what verifying a lot costs.

Usage, from the repository root::

    python benchmarks/bench_signing.py [--quick] [--json] [--check]

Each measurement runs the whole command ``harness accept --sim --sim-units N --no-html``
in-process (``harness.cli.main``, the paper's plan: 0…90° in 1° steps, 4 runs, 16 samples per
position at 8 SPS) with a fresh reports folder in a temporary directory, for plates of 2 and 8
units, after one untimed warm-up run (so that no measured run pays for importing pytest and the
numeric stack: a smaller wall time, a larger fraction). The wall time is that of the whole
command; the journals are fsynced as in production.

The signing time is counted where it is spent: :meth:`harness.station.keys.Signer.sign` is
wrapped for the duration of the run, and every signature of every signer the acceptance makes
(journal ``sig`` records, passports, manifest lines) adds the time its ``Signer`` accounts for
(the Ed25519 signature alone, ``Signer.elapsed_s``) and the time of the whole call (with the
base64 encoding). Beside it, a direct microbenchmark times the Ed25519 signature of a 64-byte
message (µs per signature, best of three) and multiplies it by the number of signatures the
acceptance made. The cost of the ``sig`` records themselves (a journal line each, canonical
JSON and SHA-256 of the chain) is timed too and reported, not counted as signing. On a machine
that other jobs share, wall-clock timings of a signature include time lost to them; the CPU time
of the signing calls over the CPU time of the whole run (every thread of this process) is
reported as well, a share that such load does not change.

Target: the signing time counted in the run is at most :data:`TARGET_FRACTION` (2 %) of the
acceptance's wall time on every plate size; the headline ``signing_fraction`` is the largest
such fraction. The microbenchmark's estimate is a cross-check, reported beside it
(``micro_fraction``, the largest over the plates): it is timed apart from the run, under
whatever load the machine has then. The verification of the lot folder
(``harness verify LOT``: every passport, journal and the manifest, signatures checked under
the simulated station's public key) is timed after each acceptance and reported in seconds per
unit (no target).

Without ``--quick`` each plate size is measured three times and the run with the best wall
time is kept; ``--quick`` measures each once and times fewer signatures in the
microbenchmark. ``--check`` exits with status 1 when the target is missed.

``run(quick)`` returns the figures as a dict for ``benchmarks/run.py``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from harness.station.journal import JournalWriter
from harness.station.keys import Signer

SIZES = (2, 8)
REPEATS = 3
QUICK_REPEATS = 1
SEED = 1
LOT = "BENCH"
TARGET_FRACTION = 0.02
MESSAGE_BYTES = 64
MICRO_SIGNATURES = 5_000
QUICK_MICRO_SIGNATURES = 1_000
MICRO_REPEATS = 3


@dataclass
class Tally:
    """Signatures made while a :func:`counting` block ran, and what they cost."""

    signatures: int = 0
    #: the Ed25519 signatures alone, as each ``Signer`` accounts for them
    signer_s: float = 0.0
    #: whole ``Signer.sign`` calls (with the base64 encoding)
    call_s: float = 0.0
    #: CPU time of the signing thread in those calls (no time lost to other processes)
    call_cpu_s: float = 0.0
    #: journal ``sig`` records appended (their line, canonical JSON, chain hash)
    sig_records: int = 0
    sig_record_s: float = 0.0


@contextlib.contextmanager
def counting() -> Iterator[Tally]:
    """Wrap :meth:`Signer.sign` and the journal's append of ``sig`` records for the block:
    every signer made inside it is counted, whoever made it."""
    tally = Tally()
    sign = Signer.sign
    append = JournalWriter.append

    def timed_sign(self: Signer, message: bytes) -> str:
        n, spent = self.count, self.elapsed_s
        t0, c0 = time.perf_counter(), time.thread_time()
        out = sign(self, message)
        tally.call_s += time.perf_counter() - t0
        tally.call_cpu_s += time.thread_time() - c0
        tally.signatures += self.count - n
        tally.signer_s += self.elapsed_s - spent
        return out

    def timed_append(self: JournalWriter, record_type: str, /, **fields: Any) -> None:
        if record_type != "sig":
            append(self, record_type, **fields)
            return
        t0 = time.perf_counter()
        append(self, record_type, **fields)
        tally.sig_record_s += time.perf_counter() - t0
        tally.sig_records += 1

    Signer.sign = timed_sign  # type: ignore[method-assign]
    JournalWriter.append = timed_append  # type: ignore[method-assign]
    try:
        yield tally
    finally:
        Signer.sign = sign  # type: ignore[method-assign]
        JournalWriter.append = append  # type: ignore[method-assign]


@contextlib.contextmanager
def _quiet(sink: IO[bytes]) -> Iterator[None]:
    """File descriptors 1 and 2 into ``sink`` for the block (pytest's output and the progress
    lines go to the descriptors, not only to ``sys.stdout``)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    try:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])


def _harness(argv: list[str], cwd: Path) -> tuple[int, float, float, str]:
    """``harness.cli.main(argv)`` in ``cwd``, its output kept aside: exit code, wall time, CPU
    time of this process (every thread), the output's tail."""
    from harness.cli import main as harness_main

    here = os.getcwd()
    with tempfile.TemporaryFile() as sink:
        os.chdir(cwd)
        try:
            with _quiet(sink):
                t0, c0 = time.perf_counter(), time.process_time()
                code = harness_main(argv)
                wall = time.perf_counter() - t0
                cpu = time.process_time() - c0
        finally:
            os.chdir(here)
        sink.seek(0)
        tail = sink.read()[-3000:].decode("utf-8", "replace")
    return code, wall, cpu, tail


def _accept_argv(n_units: int, reports: Path, seed: int) -> list[str]:
    return ["accept", "--sim", "--sim-units", str(n_units), "--sim-seed", str(seed),
            "--no-html", "--reports-dir", str(reports), "--lot", LOT]


def measure(n_units: int, *, seed: int = SEED) -> dict[str, Any]:
    """One in-process ``harness accept --sim`` of ``n_units`` in a fresh temporary folder,
    its signatures counted, then one ``harness verify`` of the lot folder."""
    with tempfile.TemporaryDirectory(prefix="bench_signing_") as tmp:
        reports = Path(tmp) / "reports"
        reports.mkdir()
        with counting() as tally:
            code, wall, cpu, tail = _harness(_accept_argv(n_units, reports, seed), Path(tmp))
        if code != 0:
            # the simulated plate is in spec: anything but exit 0 (all PASS) is a broken run
            raise RuntimeError(f"harness accept --sim --sim-units {n_units} exited with "
                               f"{code}:\n{tail}")
        vcode, verify_s, _, vtail = _harness(["verify", str(reports / LOT)], Path(tmp))
        if vcode != 0:
            raise RuntimeError(f"harness verify of the benchmark's lot exited with {vcode}:\n"
                               f"{vtail}")
    return {"units": n_units, "wall_s": wall, "cpu_s": cpu, "signatures": tally.signatures,
            "signing_s": tally.signer_s, "sign_calls_s": tally.call_s,
            "sign_calls_cpu_s": tally.call_cpu_s,
            "sig_records": tally.sig_records, "sig_records_s": tally.sig_record_s,
            "verify_s": verify_s}


def micro_us_per_signature(n: int = MICRO_SIGNATURES, repeats: int = MICRO_REPEATS,
                           size: int = MESSAGE_BYTES) -> float:
    """µs per Ed25519 signature of a ``size``-byte message: the best of ``repeats`` loops
    of ``n`` signatures."""
    private = Ed25519PrivateKey.generate()
    message = bytes(i % 256 for i in range(size))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            private.sign(message)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def _best(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    best = min(runs, key=lambda r: float(r["wall_s"]))
    return {**best, "wall_runs_s": [r["wall_s"] for r in runs]}


def run(quick: bool = False, *, seed: int = SEED) -> dict[str, Any]:
    """Measure signing and verification for plates of 2 and 8 units; a JSON-ready dict.

    ``quick`` measures each plate once instead of keeping the best of three, and times
    fewer signatures in the microbenchmark.
    """
    repeats = QUICK_REPEATS if quick else REPEATS
    us = micro_us_per_signature(QUICK_MICRO_SIGNATURES if quick else MICRO_SIGNATURES)
    with tempfile.TemporaryDirectory(prefix="bench_signing_warm_") as tmp:
        reports = Path(tmp) / "reports"
        reports.mkdir()
        code, _, _, tail = _harness(_accept_argv(1, reports, seed), Path(tmp))  # not measured
        if code != 0:
            raise RuntimeError(f"the warm-up harness accept --sim exited with {code}:\n{tail}")
    plates: dict[str, dict[str, Any]] = {}
    for n in SIZES:
        p = _best([measure(n, seed=seed) for _ in range(repeats)])
        p["signatures_per_unit"] = p["signatures"] / n
        p["us_per_signature"] = p["signing_s"] / p["signatures"] * 1e6 if p["signatures"] \
            else 0.0
        p["signing_fraction"] = p["signing_s"] / p["wall_s"]
        p["sign_calls_fraction"] = p["sign_calls_s"] / p["wall_s"]
        p["signing_cpu_fraction"] = p["sign_calls_cpu_s"] / p["cpu_s"] if p["cpu_s"] > 0 \
            else 0.0
        p["micro_signing_s"] = p["signatures"] * us * 1e-6
        p["micro_fraction"] = p["micro_signing_s"] / p["wall_s"]
        p["sig_records_fraction"] = p["sig_records_s"] / p["wall_s"]
        p["verify_s_per_unit"] = p["verify_s"] / n
        plates[str(n)] = p
    worst = max(plates.values(), key=lambda p: float(p["signing_fraction"]))
    worst_micro = max(float(p["micro_fraction"]) for p in plates.values())
    return {
        "benchmark": "signing",
        "plan": "0…90° in 1° steps, 4 runs, 16 samples at 8 SPS, --no-html",
        "seed": seed,
        "repeats": repeats,
        "plates": plates,
        "micro_us_per_signature": us,
        "micro_message_bytes": MESSAGE_BYTES,
        "signing_fraction": worst["signing_fraction"],
        "signing_fraction_plate": worst["units"],
        "micro_fraction": worst_micro,
        "target_fraction": TARGET_FRACTION,
        "meets_target": worst["signing_fraction"] <= TARGET_FRACTION,
        "verify_s_per_unit": max(float(p["verify_s_per_unit"]) for p in plates.values()),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }


def _pct(x: float) -> str:
    return f"{100 * x:.3f} %"


ROWS: tuple[tuple[str, Callable[[dict[str, Any]], str]], ...] = (
    ("wall s", lambda p: f"{p['wall_s']:.2f}"),
    ("signatures", lambda p: f"{p['signatures']:,}"),
    ("signatures per unit", lambda p: f"{p['signatures_per_unit']:.1f}"),
    ("µs per signature (in the run)", lambda p: f"{p['us_per_signature']:.1f}"),
    ("signing s", lambda p: f"{p['signing_s']:.4f}"),
    ("signing / wall", lambda p: _pct(p["signing_fraction"])),
    ("sign() calls / wall", lambda p: _pct(p["sign_calls_fraction"])),
    ("CPU s of the run", lambda p: f"{p['cpu_s']:.2f}"),
    ("sign() CPU / CPU of the run", lambda p: _pct(p["signing_cpu_fraction"])),
    ("micro estimate / wall", lambda p: _pct(p["micro_fraction"])),
    ("sig records s (not signing)", lambda p: f"{p['sig_records_s']:.4f}"),
    ("verify s", lambda p: f"{p['verify_s']:.3f}"),
    ("verify s per unit", lambda p: f"{p['verify_s_per_unit']:.3f}"),
)


def markdown(result: dict[str, Any]) -> str:
    """Markdown table: one column per plate size."""
    plates = list(result["plates"].values())
    lines = [f"harness accept --sim, {result['plan']} (seed {result['seed']}, best of "
             f"{result['repeats']}); Ed25519 microbenchmark "
             f"{result['micro_us_per_signature']:.1f} µs per signature of "
             f"{result['micro_message_bytes']} bytes", "",
             "| | " + " | ".join(f"{p['units']} units" for p in plates) + " |",
             "|---|" + "---:|" * len(plates)]
    for label, cell in ROWS:
        lines.append(f"| {label} | " + " | ".join(cell(p) for p in plates) + " |")
    lines += ["", f"- signing / wall time: at most {_pct(result['signing_fraction'])} "
              f"(microbenchmark estimate {_pct(result['micro_fraction'])}; target ≤ "
              f"{100 * result['target_fraction']:g} %: "
              f"{'met' if result['meets_target'] else 'NOT met'})",
              f"- harness verify of the lot: {result['verify_s_per_unit']:.3f} s per unit "
              "(no target)"]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true",
                        help="measure each plate once, fewer signatures in the microbenchmark")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--seed", type=int, default=SEED, help="simulation seed")
    parser.add_argument("--check", action="store_true",
                        help="exit with status 1 when the target is not met")
    args = parser.parse_args(argv)
    result = run(args.quick, seed=args.seed)
    print(json.dumps(result, indent=2) if args.json else markdown(result))
    return 1 if args.check and not result["meets_target"] else 0


if __name__ == "__main__":
    sys.exit(main())
