"""Self-contained HTML reports (plots embedded as PNG data URIs, no external files): one page
per unit from its passport, and a lot summary page over several passports."""

from __future__ import annotations

import html
import io
import multiprocessing
import os
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no display on a station PC service or in CI
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

_STYLE = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:70em;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.5em}
td,th{border:1px solid #bbb;padding:0.2em 0.6em;text-align:right}
th{background:#eee} td.l,th.l{text-align:left}
.PASS{color:#060;font-weight:bold}.FAIL{color:#b00;font-weight:bold}
.ERROR,.INCOMPLETE{color:#a60;font-weight:bold} .fail{background:#fdd}
svg{max-width:100%;height:auto}
"""


def _svg(fig: Figure) -> str:
    """Inline SVG: vector output skips rasterisation, the page stays self-contained."""
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight")
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]


def _fmt(x: Any, digits: int = 6) -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return html.escape(str(x))


_NAMES = ("bias_mps2", "scale_error_ppm", "misalignment_deg")


def _axis_figure(axis: str, entry: dict[str, Any]) -> str:
    """One figure per axis: residuals against angle per run; the convergence traces of the three
    parameters in units of each run's own tolerance band (|y| ≤ 1 is inside the band); the runs'
    values with their uncertainties, relative to the pooled value in pooled uncertainties."""
    fig, (res, conv_ax, runs_ax) = plt.subplots(
        1, 3, figsize=(12, 3.2), gridspec_kw={"width_ratios": (1.4, 1.2, 1)})
    for run in entry["runs"]:
        res.plot(run["angle_deg"], [r * 1e3 for r in run["residuals_mps2"]], ".-", ms=2,
                 lw=0.5, label=f"run {run['run']}")
    res.axhline(0.0, color="k", lw=0.5)
    res.set_xlabel("table angle, deg")
    res.set_ylabel("residual, mm/s²")
    res.set_title(f"axis {axis}: residuals", fontsize=9)
    res.legend(fontsize=6, ncol=2)
    styles = dict(zip(_NAMES, ("-", "--", ":"), strict=True))
    for i, conv in enumerate(entry["convergence"]["per_run"]):
        for name in _NAMES:
            trace, tol = conv.get("trace", {}).get(name), conv["tolerance"][name]
            if not trace or not tol:
                continue
            final = conv["final"][name]
            y = [None if v is None else (v - final) / tol for v in trace]
            conv_ax.plot(conv["n_rows"], y, styles[name], lw=0.6, color=f"C{i}")
    conv_ax.axhspan(-1.0, 1.0, alpha=0.15)
    conv_ax.set_ylim(-6.0, 6.0)
    conv_ax.set_xlabel("measurements")
    conv_ax.set_ylabel("(estimate − final) / band")
    conv_ax.set_title("convergence: bias —, scale --, misalignment ··", fontsize=9)
    pooled = entry["pooled"]
    for j, name in enumerate(_NAMES):
        u0 = pooled[name + "_u"] or 1.0
        xs = [r["run"] + 0.15 * (j - 1) for r in entry["runs"]]
        ys = [(r[name] - pooled[name]) / u0 for r in entry["runs"]]
        es = [r[name + "_u"] / u0 for r in entry["runs"]]
        runs_ax.errorbar(xs, ys, yerr=es, fmt="o", ms=3, capsize=2, label=name)
    runs_ax.axhspan(-1.0, 1.0, alpha=0.15)
    runs_ax.axhline(0.0, color="k", lw=0.6)
    runs_ax.set_xlabel("run")
    runs_ax.set_ylabel("(run − pooled) / pooled u")
    runs_ax.set_title("runs ± u against the pooled value", fontsize=9)
    runs_ax.legend(fontsize=6)
    return _svg(fig)


def unit_page(doc: dict[str, Any]) -> str:
    """The HTML page of one unit's passport."""
    unit = html.escape(str(doc["unit"]))
    verdict = str(doc["verdict"])
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{unit}</title>"
             f"<style>{_STYLE}</style></head><body>",
             f"<h1>Passport {unit} <span class='{verdict}'>{verdict}</span></h1>",
             f"<p>{html.escape(str(doc['verdict_reason']))}</p>",
             "<table>"]
    tr = doc["traceability"]
    for label, value in (("lot", doc["lot"]), ("product", doc["product"]),
                         ("station", doc["station"]["id"]),
                         ("g, m/s²", doc["station"]["g_mps2"]),
                         ("software", f"{tr['software_version']} {tr['git_revision'][:12]}"),
                         ("journal sha256", tr["journal_sha256"]),
                         ("seal sha256", doc.get("seal", {}).get("sha256", "unsealed"))):
        parts.append(f"<tr><th class='l'>{label}</th><td class='l'>{_fmt(value)}</td></tr>")
    parts.append("</table>")
    for axis, entry in doc["axes"].items():
        a = html.escape(axis)
        parts.append(f"<h2>Axis {a}</h2>")
        if "pooled" in entry:
            parts.append("<table><tr><th class='l'></th><th>bias, m/s²</th><th>scale error, "
                         "ppm</th><th>misalignment, deg</th><th>residual RMS, m/s²</th>"
                         "<th>converged at</th></tr>")
            rows = [(f"run {r['run']}", r, r.get("converged_at")) for r in entry["runs"]]
            rows.append(("pooled", entry["pooled"], entry["convergence"]["converged_at"]))
            for label, r, conv in rows:
                parts.append(
                    f"<tr><th class='l'>{label}</th>"
                    f"<td>{_fmt(r['bias_mps2'])} ± {_fmt(r['bias_mps2_u'], 2)}</td>"
                    f"<td>{_fmt(r['scale_error_ppm'])} ± {_fmt(r['scale_error_ppm_u'], 2)}</td>"
                    f"<td>{_fmt(r['misalignment_deg'])} ± "
                    f"{_fmt(r['misalignment_deg_u'], 2)}</td>"
                    f"<td>{_fmt(r['residual_rms_mps2'], 3)}</td><td>{_fmt(conv)}</td></tr>")
            parts.append("</table>")
            parts.append(f"<p>Δα measures {html.escape(entry['misalignment_measures'])}.</p>")
        parts.append("<table><tr><th class='l'>check</th><th>value</th><th>u</th>"
                     "<th>limit</th><th class='l'>rule</th><th>verdict</th></tr>")
        for c in entry["checks"]:
            cls = "" if c["verdict"] == "pass" else " class='fail'"
            parts.append(f"<tr{cls}><td class='l'>{html.escape(c['name'])}</td>"
                         f"<td>{_fmt(c['value'])}</td><td>{_fmt(c['u'], 2)}</td>"
                         f"<td>{_fmt(c['limit'])} {html.escape(c['unit'])}</td>"
                         f"<td class='l'>{html.escape(c['rule'])}</td>"
                         f"<td>{c['verdict']}</td></tr>")
        parts.append("</table>")
        if "pooled" in entry:
            parts.append(f"<div class='plot'>{_axis_figure(axis, entry)}</div>")
    parts.append("</body></html>")
    return "\n".join(parts)


def lot_page(docs: Sequence[dict[str, Any]], title: str) -> str:
    """A lot summary: one row per unit with its verdict and pooled parameters per axis."""
    counts: dict[str, int] = {}
    for d in docs:
        counts[d["verdict"]] = counts.get(d["verdict"], 0) + 1
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>"
             f"{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
             f"<h1>{html.escape(title)}</h1><p>" + ", ".join(
                 f"<span class='{k}'>{k}</span> {v}" for k, v in sorted(counts.items())) + "</p>",
             "<table><tr><th class='l'>unit</th><th>verdict</th><th class='l'>axis</th>"
             "<th>bias, m/s²</th><th>scale error, ppm</th><th>misalignment, deg</th>"
             "<th class='l'>reason</th></tr>"]
    for d in docs:
        for axis, entry in d["axes"].items():
            p = entry.get("pooled")
            vals = ("<td>–</td>" * 3 if p is None else
                    f"<td>{_fmt(p['bias_mps2'])}</td><td>{_fmt(p['scale_error_ppm'])}</td>"
                    f"<td>{_fmt(p['misalignment_deg'])}</td>")
            parts.append(f"<tr><td class='l'>{html.escape(str(d['unit']))}</td>"
                         f"<td class='{d['verdict']}'>{d['verdict']}</td>"
                         f"<td class='l'>{html.escape(axis)}</td>{vals}"
                         f"<td class='l'>{html.escape(str(d['verdict_reason']))}</td></tr>")
    parts.append("</table></body></html>")
    return "\n".join(parts)


def render_pages(docs: Sequence[dict[str, Any]]) -> list[str]:
    """Unit pages for several passports, on every core (plot rendering dominates the cost)."""
    workers = min(len(docs), os.cpu_count() or 1)
    if workers < 2:
        return [unit_page(d) for d in docs]
    context = multiprocessing.get_context("fork" if sys.platform == "linux" else "spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        return list(pool.map(unit_page, docs))


def write_text_atomic(path: Path, text: str) -> None:
    from harness.seal import write_atomic

    write_atomic(path, text.encode("utf-8"))
