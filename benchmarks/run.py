"""Run every benchmark and write the results: one command, one JSON file, one Markdown page.

Usage, from the repository root::

    python benchmarks/run.py [--quick] [--out benchmarks/results.json]

Runs, each in this process and in this order: ``bench_efficiency`` (estimator efficiency
against the Cramér–Rao bound), ``bench_station`` (station time against the physical minimum),
``bench_accept`` (wall time of ``harness accept --sim`` with 1 and 8 units), ``bench_batch``
(fit throughput), ``bench_planner`` (planned design against the paper's), ``bench_csv``
(``harness fit`` on a 1.5 M-row sweep CSV: rows/s and memory), ``bench_signing`` (the share
of ``harness accept --sim`` wall time spent signing, and ``harness verify`` per unit),
``bench_fit3d`` (the 3-D estimator against its Cramér–Rao bound, and the mounting plan's
station time against the paper's one axis at a time) and ``bench_assembly`` (assembly
passports against the simulated truth: coverage of 2u, the vector error's prediction), then —
full mode only — the test suite (``python -m pytest --sim -q -p no:cacheprovider`` in a
subprocess, in the environment this command was started with). Each benchmark module is
imported when its turn comes; one that is missing, fails or returns a result without its
headline keys is recorded with its error and the others still run, but the exit status is then
1 (a failing test suite counts as well).

Wall times on a shared machine are noisy, so the run also times a fixed reference workload —
:data:`REFERENCE_ITERATIONS` seeded ``numpy.linalg.lstsq`` solves of a 200 × 6 system with 32
right-hand sides, about 1 s, best of :data:`REFERENCE_REPEATS`, before and after the
benchmarks — and reports every wall time also as a multiple of it (``ref``): those compare
across machines and runs. BLAS is held to one thread for the whole run, as ``bench_batch``
does when run alone (its module is imported before anything imports numpy).

Writes ``--out`` (JSON; default ``benchmarks/results.json``) and the same name with ``.md``
(the benchmarks' Markdown tables), and prints the Markdown. The JSON holds at least:
``efficiency`` → design → parameter → achieved/CRB, ``station_time`` → ``overhead_ratio``,
``plate8_over_plate1``, ``planner`` → ``speedup_vs_paper``, ``sweep_csv`` →
``parse_rows_per_s``, ``memory_over_file``, ``signing`` → ``signing_fraction``,
``verify_s_per_unit``; the full result of each benchmark under ``bench_<name>``; ``status``
(per benchmark: ok, error, duration); ``wall_times``; ``reference``; ``machine``;
``durations``.
"""

from __future__ import annotations

import os
import sys

# captured before any benchmark module sets BLAS thread variables: the test suite runs in the
# environment the user started this command in
_ENV_AT_START = dict(os.environ)

import argparse  # noqa: E402
import contextlib  # noqa: E402
import datetime as dt  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run as a script: the repository's packages must be importable
    sys.path.insert(0, str(ROOT))

#: (name, module, keys its result must have)
BENCHMARKS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("efficiency", "benchmarks.bench_efficiency", ("efficiency", "absolute", "systematic")),
    ("station", "benchmarks.bench_station", ("overhead_ratio", "plate8_over_plate1", "rows")),
    ("accept", "benchmarks.bench_accept", ("wall_s_1", "wall_s_8")),
    ("batch", "benchmarks.bench_batch", ("sweeps_per_s", "variants")),
    ("planner", "benchmarks.bench_planner", ("speedup_vs_paper",)),
    ("csv", "benchmarks.bench_csv", ("parse_rows_per_s", "memory_over_file")),
    ("signing", "benchmarks.bench_signing", ("signing_fraction", "verify_s_per_unit")),
    ("fit3d", "benchmarks.bench_fit3d", ("efficiency", "station_time")),
    ("assembly", "benchmarks.bench_assembly", ("coverage_2u",
                                               "vector_ratio_realized_over_predicted")),
    ("results", "benchmarks.bench_results", ("ingest_per_s", "spc_s")),
    ("spc", "benchmarks.bench_spc", ("spc_s", "ok")),
)
TEST_COMMAND: tuple[str, ...] = ("-m", "pytest", "--sim", "-q", "-p", "no:cacheprovider")
REFERENCE_ITERATIONS = 20_000
REFERENCE_REPEATS = 3
REFERENCE_SEED = 20_240_611
DEFAULT_OUT = ROOT / "benchmarks" / "results.json"


def reference_workload(iterations: int = REFERENCE_ITERATIONS,
                       repeats: int = REFERENCE_REPEATS) -> dict[str, Any]:
    """Time the fixed reference workload: the best of ``repeats`` (s), and every timing."""
    import numpy as np  # after the benchmark modules: bench_batch sets BLAS threads first

    rng = np.random.default_rng(REFERENCE_SEED)
    a = rng.normal(size=(200, 6))
    b = rng.normal(size=(200, 32))
    times: list[float] = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(iterations):
            np.linalg.lstsq(a, b, rcond=None)
        times.append(time.perf_counter() - start)
    return {"workload": f"{iterations} seeded numpy.linalg.lstsq solves (200 x 6, 32 "
                        f"right-hand sides), best of {repeats}",
            "seconds": min(times), "runs_s": times, "numpy": np.__version__}


def combine_references(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """The reference timed before and after the benchmarks: the best of all its timings (s),
    and after/before — far from 1 when the machine's load changed during the run, which
    makes the multiples of it less trustworthy."""
    return {**before, "seconds": min(before["seconds"], after["seconds"]),
            "runs_s": [*before["runs_s"], *after["runs_s"]],
            "before_s": before["seconds"], "after_s": after["seconds"],
            "after_over_before": after["seconds"] / before["seconds"]}


@dataclass
class Outcome:
    """What running one benchmark gave: its result, or the error that stopped it."""

    name: str
    module: str
    result: dict[str, Any] | None = None
    error: str | None = None
    detail: str | None = None
    duration_s: float = 0.0
    markdown: Callable[[dict[str, Any]], str] | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        return self.error is None


def run_benchmark(name: str, module_name: str, required: Sequence[str], quick: bool
                  ) -> Outcome:
    """Import ``module_name`` now and call its ``run(quick)``; any failure is recorded."""
    out = Outcome(name, module_name)
    start = time.perf_counter()
    try:
        module: Any = importlib.import_module(module_name)
        result = module.run(quick)
        if not isinstance(result, dict):
            raise TypeError(f"run() returned {type(result).__name__}, expected a dict")
        missing = [k for k in required if k not in result]
        out.result = result
        if missing:
            raise KeyError(f"result lacks {', '.join(missing)}")
        out.markdown = getattr(module, "markdown", None)
    except Exception as exc:  # one broken benchmark must not stop the others
        out.error = f"{exc.__class__.__name__}: {exc}".splitlines()[0][:500]
        out.detail = traceback.format_exc()[-4000:]
    out.duration_s = time.perf_counter() - start
    return out


def run_test_suite(quick: bool) -> dict[str, Any]:
    """Wall time of the whole test suite against the simulator (skipped in quick mode)."""
    if quick:
        return {"skipped": True, "reason": "quick mode", "command": None}
    cmd = [sys.executable, *TEST_COMMAND]
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=_ENV_AT_START, capture_output=True, text=True,
                          check=False)
    wall = time.perf_counter() - start
    tail = [line for line in proc.stdout.splitlines() if line.strip()][-3:]
    return {"skipped": False, "command": " ".join(["python", *TEST_COMMAND]),
            "returncode": proc.returncode, "wall_s": wall, "summary": tail[-1] if tail else "",
            "tail": tail, "stderr_tail": proc.stderr[-2000:]}


def _ratio(value: float | None, ref_s: float) -> float | None:
    return None if value is None or not ref_s > 0 else value / ref_s


def wall_times(outcomes: dict[str, Outcome], tests: dict[str, Any], ref_s: float
               ) -> dict[str, dict[str, float | None]]:
    """Every wall time of the run (s) and as a multiple of the reference workload."""
    raw: dict[str, float | None] = {f"{n}.run": o.duration_s for n, o in outcomes.items()
                                    if o.ok}
    accept = outcomes["accept"].result if outcomes["accept"].ok else None
    if accept is not None:
        raw["accept.wall_s_1"] = float(accept["wall_s_1"])
        raw["accept.wall_s_8"] = float(accept["wall_s_8"])
    batch = outcomes["batch"].result if outcomes["batch"].ok else None
    if batch is not None:
        for variant, v in batch["variants"].items():
            raw[f"batch.{variant}.seconds"] = float(v["seconds"])
    station = outcomes["station"].result if outcomes["station"].ok else None
    if station is not None:
        raw["station.acquisitions"] = sum(float(r["wall_s"]) for r in station["rows"])
    sweep_csv = outcomes["csv"].result if outcomes["csv"].ok else None
    if sweep_csv is not None:
        raw["csv.parse_s"] = float(sweep_csv["parse_s"])
        raw["csv.fit_wall_s"] = float(sweep_csv["fit_wall_s"])
    signing = outcomes["signing"].result if outcomes["signing"].ok else None
    if signing is not None:
        for n, p in signing["plates"].items():
            raw[f"signing.wall_s_{n}"] = float(p["wall_s"])
            raw[f"signing.verify_s_{n}"] = float(p["verify_s"])
    if not tests.get("skipped"):
        raw["test_suite"] = float(tests["wall_s"])
    return {k: {"s": v, "ref": _ratio(v, ref_s)} for k, v in raw.items()}


def _headline(outcomes: dict[str, Outcome], name: str) -> dict[str, Any] | None:
    o = outcomes[name]
    return o.result if o.ok else None


def summary(outcomes: dict[str, Outcome]) -> dict[str, Any]:
    """The headline figures copied out of the benchmarks' results (None where one failed)."""
    eff = _headline(outcomes, "efficiency")
    station = _headline(outcomes, "station")
    planner = _headline(outcomes, "planner")
    sweep_csv = _headline(outcomes, "csv")
    signing = _headline(outcomes, "signing")
    station_keys = ("overhead_ratio", "overhead_ratio_worst", "plate8_over_plate1",
                    "continuous_over_single_shot", "target_overhead_ratio", "meets_overhead")
    return {
        "efficiency": eff["efficiency"] if eff is not None else None,
        "station_time": ({k: station.get(k) for k in station_keys}
                         if station is not None else None),
        "planner": ({k: planner.get(k) for k in ("speedup_vs_paper",
                                                 "predicted_speedup_vs_paper",
                                                 "all_confirmed")}
                    if planner is not None else None),
        "sweep_csv": ({k: sweep_csv.get(k) for k in ("parse_rows_per_s", "memory_over_file",
                                                     "fit_rows_per_s", "fit_memory_over_file",
                                                     "meets_rows_per_s", "meets_memory")}
                      if sweep_csv is not None else None),
        "signing": ({k: signing.get(k) for k in ("signing_fraction", "micro_fraction",
                                                 "micro_us_per_signature", "meets_target",
                                                 "verify_s_per_unit")}
                    if signing is not None else None),
    }


def _fmt(x: Any, spec: str = ".3g") -> str:
    if x is None:
        return "–"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return format(x, spec) if isinstance(x, int | float) else str(x)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |",
            "|" + "|".join("---" if i == 0 else "---:" for i in range(len(header))) + "|",
            *("| " + " | ".join(r) + " |" for r in rows)]


def _accept_markdown(r: dict[str, Any], ref_s: float) -> str:
    rows = [[str(p["units"]), _fmt(p["wall_s"], ".2f"), _fmt(_ratio(p["wall_s"], ref_s), ".2f"),
             _fmt(p["station_s"], ".1f")] for p in r["plates"].values()]
    lines = [f"{r['plan']}, seed {r['seed']}, best of {r['repeats']}", "",
             *_table(["units", "wall s", "wall / ref", "station s"], rows), "",
             f"- station time 8 / 1 units: {_fmt(r['plate8_over_plate1'], '.3f')} (target ≤ "
             f"{r['target_plate_ratio']:g}: {'met' if r['meets_plate_ratio'] else 'NOT met'})",
             f"- wall time of 8 units: {_fmt(r['wall_s_8'], '.2f')} s (target ≤ "
             f"{r['target_wall_s']:g} s: {'met' if r['meets_wall'] else 'NOT met'})"]
    return "\n".join(lines)


def _batch_markdown(r: dict[str, Any], ref_s: float) -> str:
    rows = [[name, _fmt(v["sweeps_per_s"], ",.0f"), _fmt(v["seconds"], ".4f"),
             _fmt(_ratio(v["seconds"], ref_s), ".4f"),
             _fmt(v["sweeps_per_s"] * ref_s, ",.0f")] for name, v in r["variants"].items()]
    rows.append(["fit() loop", _fmt(r["loop_sweeps_per_s"], ",.0f"), "–", "–",
                 _fmt(r["loop_sweeps_per_s"] * ref_s, ",.0f")])
    lines = [f"{r['points_per_sweep']}-point sweeps, {r['sweeps']} per call, best of "
             f"{r['repeats']} (threads: {r['threads']})", "",
             *_table(["layout", "sweeps/s", "call s", "call / ref", "sweeps per ref"], rows),
             "",
             f"- speedup over the fit() loop: {_fmt(r['speedup'], ',.0f')}×; max relative "
             f"difference {_fmt(r['max_rel_diff_vs_loop'], '.2e')}",
             f"- target {r['target_sweeps_per_s']:,} sweeps/s: "
             f"{'met' if r['meets_target'] else 'NOT met'}"]
    return "\n".join(lines)


def _tests_markdown(t: dict[str, Any], ref_s: float) -> str:
    if t.get("skipped"):
        return f"skipped ({t['reason']})"
    rows = [[f"`{t['command']}`", str(t["returncode"]), _fmt(t["wall_s"], ".1f"),
             _fmt(_ratio(t["wall_s"], ref_s), ".1f"), t["summary"]]]
    return "\n".join(_table(["command", "exit", "wall s", "wall / ref", "summary"], rows))


TITLES = {"efficiency": "Estimator efficiency (bench_efficiency)",
          "station": "Station time (bench_station)",
          "accept": "Acceptance wall time (bench_accept)",
          "batch": "Batch fit throughput (bench_batch)",
          "planner": "Planner (bench_planner)",
          "csv": "Sweep CSV reading (bench_csv)",
          "signing": "Signing and verification (bench_signing)",
          "fit3d": "3-D fit against its bound, and the mounting plan's station time (bench_fit3d)",
          "assembly": "Assembly passports against the simulated truth (bench_assembly)",
          "results": "Results database at scale (bench_results)",
          "spc": "SPC over 10⁵ attempt records (bench_spc)"}
OWN_MARKDOWN: dict[str, Callable[[dict[str, Any], float], str]] = {
    "accept": _accept_markdown, "batch": _batch_markdown}


def markdown(doc: dict[str, Any], outcomes: dict[str, Outcome]) -> str:
    """The results page: every benchmark's tables, the test suite, the wall times."""
    ref = doc["reference"]
    ref_s = float(ref["seconds"])
    m = doc["machine"]
    parts = [f"# Benchmark results ({'quick' if doc['quick'] else 'full'} run, "
             f"{doc['finished_utc']})", "",
             f"Machine: {m['platform']}, {m['cpus']} CPUs, Python {m['python']}, git "
             f"{m['git_revision'][:12] or 'unknown'}. Reference workload: {ref['workload']}: "
             f"**{ref_s:.3f} s** (wall / ref below is a wall time in units of it; timed "
             f"before and after the benchmarks, after/before "
             f"{ref['after_over_before']:.3f})."]
    for name, o in outcomes.items():
        parts += ["", f"## {TITLES[name]}", ""]
        if not o.ok or o.result is None:
            parts.append(f"**failed**: {o.error}")
            continue
        try:
            if name in OWN_MARKDOWN:
                parts.append(OWN_MARKDOWN[name](o.result, ref_s))
            elif o.markdown is not None:
                parts.append(o.markdown(o.result))
            else:
                parts.append("```json\n" + json.dumps(o.result, indent=2, default=_jsonable)
                             + "\n```")
        except Exception as exc:  # a broken table must not lose the others
            parts.append(f"**markdown failed**: {exc.__class__.__name__}: {exc}")
        parts.append(f"\n_run time {o.duration_s:.1f} s "
                     f"({_fmt(_ratio(o.duration_s, ref_s), '.1f')} × ref)_")
    parts += ["", "## Test suite", "", _tests_markdown(doc["test_suite"], ref_s), "",
              "## Wall times", "",
              *_table(["what", "s", "× ref"],
                      [[k, _fmt(v["s"], ".3f"), _fmt(v["ref"], ".3f")]
                       for k, v in doc["wall_times"].items()])]
    if doc["failed"]:
        parts += ["", f"**Failed: {', '.join(doc['failed'])}**"]
    return "\n".join(parts) + "\n"


def _jsonable(x: Any) -> Any:
    """numpy scalars and arrays, paths and the like, for json.dumps."""
    if hasattr(x, "tolist"):
        return x.tolist()
    if hasattr(x, "item"):
        return x.item()
    return str(x)


def machine_info() -> dict[str, Any]:
    try:
        from harness.station.accept import git_revision
        revision = git_revision()
    except Exception:  # the revision is information only
        revision = ""
    return {"platform": platform.platform(), "machine": platform.machine(),
            "processor": platform.processor(), "python": platform.python_version(),
            "implementation": platform.python_implementation(), "cpus": os.cpu_count(),
            "git_revision": revision}


def _prepare_threads() -> None:
    """Import bench_batch before anything imports numpy, so that it holds BLAS to one thread
    for the whole run as it does when run alone (it reads the variables only then)."""
    with contextlib.suppress(Exception):  # a failure is recorded when its turn comes
        importlib.import_module("benchmarks.bench_batch")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true",
                        help="each benchmark's quick mode; the test suite is skipped")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help="JSON results file (the Markdown goes beside it as .md)")
    args = parser.parse_args(argv)
    out_json: Path = args.out
    out_md = out_json.with_suffix(".md")
    started = time.perf_counter()
    _prepare_threads()
    print("reference workload ...", file=sys.stderr, flush=True)
    reference_before = reference_workload()
    outcomes: dict[str, Outcome] = {}
    for name, module, required in BENCHMARKS:
        print(f"{module} ...", file=sys.stderr, flush=True)
        o = run_benchmark(name, module, required, args.quick)
        outcomes[name] = o
        state = "ok" if o.ok else f"FAILED: {o.error}"
        print(f"  {state} ({o.duration_s:.1f} s)", file=sys.stderr, flush=True)
    print("test suite ..." if not args.quick else "test suite skipped (quick)",
          file=sys.stderr, flush=True)
    tests = run_test_suite(args.quick)
    print("reference workload again ...", file=sys.stderr, flush=True)
    reference = combine_references(reference_before, reference_workload())
    failed = [n for n, o in outcomes.items() if not o.ok]
    if not tests.get("skipped") and tests.get("returncode") != 0:
        failed.append("test_suite")
    ref_s = float(reference["seconds"])
    total_s = time.perf_counter() - started
    doc: dict[str, Any] = {
        **summary(outcomes),
        "quick": args.quick,
        "finished_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%SZ"),
        "machine": machine_info(),
        "reference": reference,
        "status": {n: {"ok": o.ok, "module": o.module, "error": o.error, "detail": o.detail,
                       "duration_s": o.duration_s,
                       "duration_ref": _ratio(o.duration_s, ref_s)}
                   for n, o in outcomes.items()},
        "test_suite": tests,
        "wall_times": wall_times(outcomes, tests, ref_s),
        "durations": {**{n: o.duration_s for n, o in outcomes.items()},
                      "test_suite": None if tests.get("skipped") else tests["wall_s"],
                      "total_s": total_s},
        "failed": failed,
        **{f"bench_{n}": o.result for n, o in outcomes.items()},
    }
    page = markdown(doc, outcomes)
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(doc, indent=2, default=_jsonable) + "\n", encoding="utf-8")
    out_md.write_text(page, encoding="utf-8")
    print(page)
    print(f"wrote {out_json} and {out_md}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
