"""Self-contained HTML reports (plots inline as SVG, no external files): one page per unit from
its passport, and a lot summary page over several passports. The unit page links to the lot
page (``index.html`` in the same folder) and the lot page to each unit page (``<unit>.html``)."""

from __future__ import annotations

import datetime as dt
import html
import multiprocessing
import os
import re
import sys
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from harness.station.report_labels import (
    BASE_STYLE,
    DASH,
    PARAMETERS,
    check_columns,
    check_label,
    has_u,
    measured,
    plain,
    spelled,
    with_unit,
)
from harness.station.report_plots import codes_figure, convergence_figure, runs_figure

_STYLE = BASE_STYLE + """.PASS{color:#060;font-weight:bold}.FAIL{color:#b00;font-weight:bold}
.ERROR,.INCOMPLETE{color:#a60;font-weight:bold} tr.fail td{background:#fdd}
.summary{border:2px solid #888;border-radius:6px;padding:0.6em 1em;margin:0.8em 0 1.2em}
.s-FAIL{border-color:#b00;background:#fff5f5}.s-PASS{border-color:#060;background:#f5fff5}
.s-ERROR,.s-INCOMPLETE{border-color:#a60;background:#fffaf0} .verdict{font-size:1.5em}
.summary ul{margin:0.3em 0} tr.earlier td{color:#777}
.banner{background:#b00;color:#fff;font-weight:bold;padding:0.8em 1em;font-size:1.15em;
 border-radius:6px}
figure{margin:0.5em 0 1.5em} figure svg{width:100%;height:auto}
table.checks{width:100%} td.rule{min-width:11em} table.checks code{overflow-wrap:anywhere}
figcaption{font-size:0.9em;color:#444} code{font-size:0.9em;color:#555}
"""


def _e(x: Any) -> str:
    return html.escape(str(x))


def anchor(axis: str, check: str) -> str:
    """The id of a check's row on its unit page (letters, digits, - and _ only)."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", f"check-{axis}-{check}")


def utc_text(ms: Any) -> str:
    """Milliseconds since the epoch as a UTC date and time; a dash if absent."""
    if not isinstance(ms, int) or isinstance(ms, bool):
        return DASH
    return dt.datetime.fromtimestamp(ms / 1000.0, dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def axis_verdict(doc: Mapping[str, Any], entry: Mapping[str, Any]) -> str:
    """The verdict of one axis from its own checks: FAIL if one fails; an axis the analysis
    never reached (no pooled result) of an ERROR/INCOMPLETE unit carries the unit's verdict."""
    if any(c["verdict"] != "pass" for c in entry["checks"]):
        return "FAIL"
    if "pooled" not in entry and "fit3d" not in entry:
        return str(doc["verdict"]) if doc["verdict"] in ("ERROR", "INCOMPLETE") else "FAIL"
    return "PASS"


def pooled_numbers(entry: Mapping[str, Any]) -> dict[str, Any] | None:
    """An axis's pooled numbers by the per-axis names: a 3-D axis's fit gives bias and scale
    error, and its direction's angle from nominal stands for the misalignment."""
    if "pooled" in entry:
        return dict(entry["pooled"])
    fit = entry.get("fit3d")
    if not isinstance(fit, Mapping):
        return None
    p = dict(fit["pooled"])
    p["misalignment_deg"] = p["direction_error_deg"]
    p["misalignment_deg_u"] = p["direction_u_deg"]
    return p


def failing_checks(doc: Mapping[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    out = [(axis, c) for axis, entry in doc["axes"].items() for c in entry["checks"]
           if c["verdict"] != "pass"]
    block = doc.get("assembly")
    if isinstance(block, Mapping):
        out += [("assembly", c) for c in block.get("checks") or [] if c["verdict"] != "pass"]
    return out


def _head(title: str) -> str:
    return (f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>{_e(title)}"
            f"</title><style>{_STYLE}</style></head><body>")


def _banner(problem: str | None) -> str:
    if problem is None:
        return ""
    return (f"<div class='banner' id='seal-banner'>SEAL DOES NOT HOLD: {_e(problem)}. "
            "This page shows content that is not the sealed record; do not accept it.</div>")


def _check_value(c: Mapping[str, Any]) -> str:
    return with_unit(measured(c["value"], c["u"]) if has_u(c) else plain(c["value"]), c["unit"])


def _summary(doc: Mapping[str, Any], unit: str) -> str:
    verdict = str(doc["verdict"])
    out = [f"<div class='summary s-{verdict}' id='summary'>",
           f"<div><span class='verdict {verdict}'>{verdict}</span> — unit {_e(unit)}, lot "
           f"<a href='index.html'>{_e(doc['lot'])}</a></div>",
           f"<div>{_e(doc['verdict_reason'])}</div>"]
    failed = failing_checks(doc)
    if failed:
        out.append("<div>Failing checks:</div><ul>")
        for axis, c in failed:
            out.append(f"<li><a href='#{anchor(axis, c['name'])}'>axis {_e(axis)}: "
                       f"{_e(check_label(c['name']))}</a> <code>{_e(c['name'])}</code>: "
                       f"{_check_value(c)}, limit {with_unit(plain(c['limit']), c['unit'])} "
                       f"({_e(spelled(c['rule']))})</li>")
        out.append("</ul>")
    axes = " · ".join(
        f"<a href='#axis-{_e(axis)}'>axis {_e(axis)}</a> <span class='{v}'>{v}</span>"
        for axis, v in ((a, axis_verdict(doc, e)) for a, e in doc["axes"].items()))
    out.append(f"<div>{axes} · <a href='#events'>events and retries "
               f"({len(doc.get('events') or [])})</a></div></div>")
    return "\n".join(out)


def _meta(doc: Mapping[str, Any]) -> str:
    tr, st = doc["traceability"], doc["station"]
    sealed = seal_text(doc.get("seal"))
    rows = (("lot", f"<a href='index.html'>{_e(doc['lot'])}</a> (lot page)"),
            ("product", _e(doc["product"])),
            ("started", _e(utc_text(tr.get("started_utc_ms")))),
            ("finished", _e(utc_text(tr.get("finished_utc_ms")))),
            ("station", _e(st["id"]) + (" (simulated station)" if st.get("simulated") else "")),
            ("operator", _e(st["operator"])),
            ("local gravity g", _e(f"{with_unit(plain(st['g_mps2']), 'm/s^2')} "
                                   f"({st['g_source']})")),
            ("software", _e(f"{tr['software_version']} (revision {tr['git_revision'][:12]})")),
            ("journal sha256", f"<code>{_e(tr['journal_sha256'])}</code>"),
            ("seal", f"<code>{_e(sealed)}</code>"))
    return "<table>" + "".join(f"<tr><th class='l'>{k}</th><td class='l'>{v}</td></tr>"
                               for k, v in rows) + "</table>"


def _parameters_table(doc: Mapping[str, Any], entry: Mapping[str, Any]) -> str:
    limits = doc["spec"]["limits"]
    head = "".join(f"<th>{label}, {u}</th>" for _, label, u in PARAMETERS)
    out = [f"<table><tr><th class='l'></th>{head}<th>residual RMS, m/s²</th>"
           "<th>converged at</th></tr>"]
    rows = [(f"run {int(r['run'])}", r, r.get("converged_at")) for r in entry["runs"]]
    rows.append(("<b>pooled</b>", entry["pooled"], entry["convergence"]["converged_at"]))
    for label, r, conv in rows:
        cells = "".join(f"<td>{measured(r[n], r[n + '_u'])}</td>" for n, _, _ in PARAMETERS)
        out.append(f"<tr><th class='l'>{label}</th>{cells}"
                   f"<td>{plain(r['residual_rms_mps2'])}</td><td>{plain(conv)}</td></tr>")
    lim = "".join(f"<td>{_limit(limits, n, '±')}</td>" for n, _, _ in PARAMETERS)
    out.append(f"<tr><th class='l'>limit</th>{lim}<td>{_limit(limits, 'residual_rms_mps2', '≤')}"
               f"</td><td></td></tr></table>")
    return "\n".join(out)


def _limit(limits: Mapping[str, Any], name: str, sign: str) -> str:
    spec = limits.get(name)
    return DASH if not isinstance(spec, dict) else f"{sign}{plain(spec.get('limit'))}"


def _checks_table(axis: str, entry: Mapping[str, Any]) -> str:
    out = ["<table class='checks'><tr><th class='l'>check</th><th>value</th><th>u</th>"
           "<th>limit</th>"
           "<th class='l'>rule</th><th>verdict</th></tr>"]
    for c in entry["checks"]:
        ok = c["verdict"] == "pass"
        value, u = check_columns(c)
        out.append(f"<tr id='{anchor(axis, c['name'])}'{'' if ok else ' class=fail'}>"
                   f"<td class='l'>{_e(check_label(c['name']))} <code>{_e(c['name'])}</code>"
                   f"</td><td>{value}</td><td>{u}</td>"
                   f"<td>{with_unit(plain(c['limit']), c['unit'])}</td>"
                   f"<td class='l rule'>{_e(spelled(c['rule']))}</td>"
                   f"<td class='{'PASS' if ok else 'FAIL'}'>{'pass' if ok else 'FAIL'}</td></tr>")
    out.append("</table>")
    return "\n".join(out)


def _figure(svg: str | None, caption: str) -> str:
    return "" if svg is None else f"<figure>{svg}<figcaption>{caption}</figcaption></figure>"


def _axis_section(doc: Mapping[str, Any], axis: str, entry: Mapping[str, Any]) -> str:
    verdict = axis_verdict(doc, entry)
    out = [f"<h2 id='axis-{_e(axis)}'>Axis {_e(axis)} <span class='{verdict}'>{verdict}</span>"
           "</h2>"]
    if "pooled" in entry:
        out.append(_parameters_table(doc, entry))
        out.append(f"<p>Values ± standard uncertainty u, rounded to two significant digits "
                   f"of u; converged at: the measurement from which the estimate stays within "
                   f"tolerance. The misalignment measures "
                   f"{_e(entry['misalignment_measures'])}.</p>")
    out.append(_checks_table(axis, entry))
    if "pooled" in entry:
        e = dict(entry)
        out.append(_figure(codes_figure(axis, e),
                           "Top: mean ADC code of each position against the read-back table "
                           "angle (run 1 in full colour, the other runs faint) and the model "
                           "fitted to run 1. Bottom: residual (measured − fitted) of every run, "
                           "in mm/s²."))
        out.append(_figure(convergence_figure(axis, e),
                           "Each run's estimate from its first n measurements, in the "
                           "parameter's unit; shaded: each run's final value ± the convergence "
                           "tolerance; dashed: where the axis counts as converged. The y range "
                           "is cut to ±4 tolerances, so the first estimates leave the panel."))
        out.append(_figure(runs_figure(axis, e),
                           "Each run's value ± u; grey line and band: the pooled value ± its u. "
                           "Runs that scatter beyond their error bars fail the χ² check."))
    return "\n".join(out)


def _vec(v: Sequence[float]) -> str:
    return "(" + ", ".join(f"{float(x):+.6f}" for x in v) + ")"


def _assembly_section(block: Mapping[str, Any]) -> str:
    """A 3-D assembly: each axis's measured direction and numbers, the compensation a firmware
    applies, and the vector error predicted and measured on the held-out orientations."""
    out = [f"<h2 id='assembly'>Assembly {_e(block['name'])}</h2>",
           f"<p>Fitted from every mounting at once: {_e(', '.join(block['mountings']))}"
           f"{' (with the second-order term K2)' if block.get('k2_fitted') else ''}. "
           "Directions are unit vectors in the cube frame.</p>",
           "<table><tr><th class='l'>axis</th><th class='l'>direction</th>"
           "<th>from nominal, °</th><th>u, °</th><th>bias, m/s²</th><th>scale error, ppm</th>"
           "<th>residual RMS, m/s²</th></tr>"]
    for name in block["axes_order"]:
        a = block["axes"][name]
        out.append(f"<tr><td class='l'>{_e(name)}</td><td class='l'><code>"
                   f"{_e(_vec(a['direction']))}</code></td>"
                   f"<td>{plain(a['direction_error_deg'])}</td>"
                   f"<td>{plain(a['direction_u_deg'])}</td>"
                   f"<td>{measured(a['bias_mps2'], a['bias_mps2_u'])}</td>"
                   f"<td>{measured(a['scale_error_ppm'], a['scale_error_ppm_u'])}</td>"
                   f"<td>{plain(a['residual_rms_mps2'])}</td></tr>")
    out.append("</table>")
    comp = block["compensation"]
    head = "".join(f"<th>{_e(n)}</th>" for n in block["axes_order"])
    out.append(f"<p>Compensation <code>{_e(comp['model'])}</code> (matrix in m/s² per code; "
               "<code>harness export</code> writes it for a firmware):</p>")
    out.append(f"<table><tr><th class='l'></th>{head}<th>offset, m/s²</th></tr>")
    for label, row, off in zip("xyz", comp["matrix"], comp["offset_mps2"], strict=True):
        cells = "".join(f"<td>{float(v):.6g}</td>" for v in row)
        out.append(f"<tr><th class='l'>{label}</th>{cells}<td>{float(off):.6g}</td></tr>")
    out.append("</table>")
    ve = block["vector_error"]
    hold = block.get("holdout")
    text = (f"Predicted vector error from the passport's own uncertainties: "
            f"{plain(ve['predicted_rms_mps2'])} m/s² RMS; the paper's figure for this layout "
            f"and these axes: {plain(ve['paper_figure_mps2'])} m/s².")
    if isinstance(hold, Mapping):
        text += (f" On {int(hold['positions'])} held-out orientations: "
                 f"{plain(hold['rms_before_mps2'])} m/s² RMS before compensation (nominal), "
                 f"{plain(hold['rms_after_mps2'])} m/s² after.")
    out.append(f"<p>{_e(text)}</p>")
    if block.get("checks"):
        out.append(_checks_table("assembly", block))
    return "\n".join(out)


def _events(doc: Mapping[str, Any]) -> str:
    events = list(doc.get("events") or [])
    retries = doc["traceability"].get("retries")
    retry_events = sum(1 for ev in events if ev.get("kind") == "retry")
    out = ["<h2 id='events'>Events and retries</h2>",
           f"<p>Bounded retries recovered by the drivers: "
           f"{DASH if retries is None else plain(retries)} in total; "
           f"positions with retries: {retry_events}. Events: {len(events)}.</p>"]
    if events:
        out.append("<table><tr><th class='l'>kind</th><th class='l'>device</th><th>run</th>"
                   "<th>position</th><th>station time, s</th><th class='l'>message</th></tr>")
        for ev in events:
            run, index = ev.get("run"), ev.get("index")
            out.append(f"<tr><td class='l'>{_e(ev.get('kind'))}</td>"
                       f"<td class='l'>{_e(ev.get('device'))}</td>"
                       f"<td>{DASH if run is None else int(run) + 1}</td>"
                       f"<td>{DASH if index is None else int(index) + 1}</td>"
                       f"<td>{plain(ev.get('t_s'))}</td>"
                       f"<td class='l'>{_e(ev.get('message'))}</td></tr>")
        out.append("</table>")
    return "\n".join(out)


def seal_text(seal: Any) -> str:
    """The seal as the page shows it: who signed (the key id) and the digest. What the page
    shows is not a verification; ``harness verify`` is."""
    if not isinstance(seal, Mapping) or not seal:
        return DASH
    digest = f"sha256 {seal.get('sha256', DASH)}"
    if seal.get("algorithm") == "ed25519":
        return f"Ed25519 signature by key {seal.get('key_id', DASH)}; {digest}"
    return f"not signed; {digest}"


def attempt_of(doc: Mapping[str, Any]) -> int:
    """The passport's attempt (1 for a passport older than attempts, or one without it)."""
    attempt = doc.get("attempt")
    return attempt if type(attempt) is int and attempt >= 1 else 1


def resumed_of(doc: Mapping[str, Any]) -> int:
    """How many times the passport's attempt had been resumed when it was sealed (0)."""
    resumed = doc.get("resumed")
    return resumed if type(resumed) is int and resumed >= 0 else 0


def _order(doc: Mapping[str, Any]) -> tuple[int, int]:
    return attempt_of(doc), resumed_of(doc)


def unit_page(doc: dict[str, Any], seal_problem: str | None = None) -> str:
    """The HTML page of one unit's passport; ``seal_problem`` (why the seal does not hold)
    puts a banner at the top."""
    unit = str(doc["unit"])
    parts = [_head(f"Passport {unit}"), _banner(seal_problem),
             f"<h1>Passport {_e(unit)} <span class='{doc['verdict']}'>{_e(doc['verdict'])}"
             "</span></h1>", _summary(doc, unit), _meta(doc)]
    if isinstance(doc.get("assembly"), Mapping):
        parts.append(_assembly_section(doc["assembly"]))
    for axis, entry in doc["axes"].items():
        parts.append(_axis_section(doc, axis, entry))
    parts.append(_events(doc))
    parts.append("</body></html>")
    return "\n".join(parts)


def _distinct(values: Sequence[Any]) -> str:
    return ", ".join(_e(v) for v in dict.fromkeys(values)) or DASH


def _lot_limits(docs: Sequence[Mapping[str, Any]]) -> str:
    out = []
    for sha, doc in {d["spec"]["sha256"]: d for d in docs}.items():
        lim = doc["spec"]["limits"]
        parts = [f"{label} {_limit(lim, n, '±')} {u}".replace(" °", "°")
                 for n, label, u in PARAMETERS]
        out.append(f"<p>Limits ({_e(doc['spec']['product'])}, spec <code>{_e(sha[:12])}</code>):"
                   f" {', '.join(parts)}; a parameter passes when |value| + "
                   f"{plain(doc['spec']['guard_band_u'])}·u is within its limit.</p>")
    return "\n".join(out)


def _lot_limit_row(docs: Sequence[Mapping[str, Any]]) -> str:
    """The limits under the table's head, when every unit was judged by the same spec."""
    if len({d["spec"]["sha256"] for d in docs}) != 1:
        return ""
    limits = docs[0]["spec"]["limits"]
    return ("<tr><th class='l' colspan='5'>limit</th>"
            + "".join(f"<th>{_limit(limits, n, '±')}</th>" for n, _, _ in PARAMETERS)
            + "<th></th></tr>")


def lot_page(docs: Sequence[dict[str, Any]], title: str,
             seal_problems: Mapping[str, str] | None = None) -> str:
    """A lot summary: per unit, every attempt (a retest is a new attempt; the unit stands on
    its highest attempt present, marked current), and per attempt and axis the pooled
    parameters ± u, the axis's own verdict and its failing checks, linked to the attempt's unit
    page. The counts are of the units' current attempts. ``seal_problems`` (why a seal does not
    hold, by unit or by passport file name) puts a banner at the top and marks the rows: a unit
    name marks every attempt of the unit, a file name that attempt alone."""
    by_unit: dict[str, list[dict[str, Any]]] = {}
    for d in docs:
        by_unit.setdefault(str(d["unit"]), []).append(d)
    for attempts in by_unit.values():
        attempts.sort(key=_order)
    current = {u: _order(a[-1]) for u, a in by_unit.items()}
    counts: dict[str, int] = {}
    for attempts in by_unit.values():
        verdict = str(attempts[-1]["verdict"])
        counts[verdict] = counts.get(verdict, 0) + 1
    retests = f" ({len(docs)} passports)" if len(docs) > len(by_unit) else ""
    problems = dict(seal_problems or {})
    starts = [d["traceability"].get("started_utc_ms") for d in docs]
    ends = [d["traceability"].get("finished_utc_ms") for d in docs]
    starts_i = [s for s in starts if isinstance(s, int)]
    ends_i = [s for s in ends if isinstance(s, int)]
    parts = [_head(title),
             _banner("; ".join(f"{u}: {p}" for u, p in problems.items()) if problems else None),
             f"<h1>{_e(title)}</h1>",
             "<div class='summary'>" + ", ".join(
                 f"<span class='{k}'>{k}</span> {v}" for k, v in sorted(counts.items()))
             + f" of {len(by_unit)} units{retests}</div>",
             "<table>"
             f"<tr><th class='l'>measured</th><td class='l'>"
             f"{_e(utc_text(min(starts_i) if starts_i else None))} to "
             f"{_e(utc_text(max(ends_i) if ends_i else None))}</td></tr>"
             f"<tr><th class='l'>station</th><td class='l'>"
             f"{_distinct([d['station']['id'] for d in docs])}</td></tr>"
             f"<tr><th class='l'>operator</th><td class='l'>"
             f"{_distinct([d['station']['operator'] for d in docs])}</td></tr>"
             f"<tr><th class='l'>software</th><td class='l'>"
             f"{_distinct([d['traceability']['software_version'] for d in docs])}</td></tr>"
             "</table>",
             _lot_limits(docs),
             "<table><tr><th class='l'>unit</th><th class='l'>attempt</th><th>unit verdict</th>"
             "<th class='l'>axis</th><th>axis verdict</th>"
             + "".join(f"<th>{label}, {u}</th>" for _, label, u in PARAMETERS)
             + "<th class='l'>failing checks of the axis</th></tr>"
             + _lot_limit_row(docs)]
    for unit, attempts in by_unit.items():
        for d in attempts:
            parts += _lot_rows(d, unit, current[unit], problems)
    parts.append("</table><p>Values ± standard uncertainty, pooled over the unit's runs. "
                 "A unit fails when any check of any axis fails; each axis shows the verdict "
                 "of its own checks. A retest is a new attempt; the unit stands on its current "
                 "attempt, the highest.</p></body></html>")
    return "\n".join(parts)


def _lot_rows(d: Mapping[str, Any], unit: str, current: tuple[int, int],
              problems: Mapping[str, str]) -> list[str]:
    """The lot table's rows of one passport: one per axis, unit and attempt cells spanning."""
    from harness.station.attempts import file_name

    attempt, resumed = _order(d)
    is_current = (attempt, resumed) == current
    page = file_name(unit, attempt, "html", resumed)
    broken = unit in problems or file_name(unit, attempt, "passport", resumed) in problems
    label = f"{attempt}" + (f", resumed {resumed}" if resumed else "")
    if is_current:
        note = "<b>(current)</b>"
    elif attempt == current[0]:
        note = f"(resumed: see resumed {current[1]})"
    else:
        note = f"(retested: attempt {current[0]})"
    axes = list(d["axes"].items())
    rows = []
    for i, (axis, entry) in enumerate(axes):
        p = pooled_numbers(entry)
        vals = "".join(f"<td>{DASH if p is None else measured(p[n], p[n + '_u'])}</td>"
                       for n, _, _ in PARAMETERS)
        failed = ", ".join(
            f"<a href='{_e(page)}#{anchor(axis, c['name'])}'>{_e(check_label(c['name']))}"
            f"</a>" for c in entry["checks"] if c["verdict"] != "pass") or DASH
        av = axis_verdict(d, entry)
        span = f" rowspan='{len(axes)}'" if len(axes) > 1 else ""
        head = "" if i else (
            f"<td{span} style='text-align:left'><a href='{_e(page)}'>{_e(unit)}</a>"
            + (" <b class='FAIL'>seal does not hold</b>" if broken else "")
            + f"</td><td class='l attempt'{span}>{label} {note}"
            + f"</td><td class='{d['verdict']}'{span}>{d['verdict']}</td>")
        cls = "" if is_current else " class='earlier'"
        rows.append(f"<tr{cls}>{head}<td class='l'>{_e(axis)}</td><td class='{av}'>{av}</td>"
                    f"{vals}<td class='l'>{failed}</td></tr>")
    return rows


def render_pages(docs: Sequence[dict[str, Any]]) -> list[str]:
    """Unit pages for several passports, on every core (plot rendering dominates the cost)."""
    workers = min(len(docs), os.cpu_count() or 1)
    if workers < 2:
        return [unit_page(d) for d in docs]
    context = multiprocessing.get_context("fork" if sys.platform == "linux" else "spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        return list(pool.map(unit_page, docs))


def write_text_atomic(path: Path, text: str) -> None:
    from harness.station.seal import write_atomic

    write_atomic(path, text.encode("utf-8"))
