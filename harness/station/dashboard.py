"""The SPC dashboard: one self-contained HTML file (plots inline as SVG, drawn with matplotlib
as the unit reports are) from a :class:`harness.station.spc.SpcReport` — the capability
summary table, yield and first-pass yield, an I-MR chart per product, station, axis and
parameter (spec limits dashed, Western Electric hits in red) with the X̄–S chart of its lots
beside it, and station health (table zero, residual RMS, station time, retries per lot, each
with its CUSUM alarm). Lots and units link to
their pages beside the passports (``<reports>/<lot>/index.html``, ``<unit>.html``), relative to
the dashboard's folder."""

from __future__ import annotations

import datetime as dt
import html
import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no display on a station PC service or in CI
import matplotlib.pyplot as plt

from harness.station.report_labels import BASE_STYLE
from harness.station.report_plots import _RC, WIDTH_IN, _plain_ticks, _svg
from harness.station.spc import PLOT_POINTS, HealthSeries, ParameterSpc, SpcReport, StationHealth

#: A Cpk below this is flagged on the summary (the usual demand on a production process).
CPK_TARGET = 1.33
#: Most lot names written under an X̄–S chart's axis (the others' ticks stay unlabelled).
MAX_LOT_LABELS = 16
#: Parameter name → label and unit on the page.
LABELS: dict[str, tuple[str, str]] = {
    "bias_mps2": ("bias", "m/s²"), "scale_error_ppm": ("scale error", "ppm"),
    "misalignment_deg": ("misalignment", "°"), "direction_error_deg": ("direction error", "°"),
    "table_zero_deg": ("table zero", "°"), "residual_rms_mps2": ("residual RMS", "m/s²"),
    "station_time_s": ("station time per unit", "s"), "retries_per_lot": ("retries per lot",
                                                                             "retries")}

_STYLE = BASE_STYLE + """
td.low{background:#fdd;font-weight:bold} td.alarm{color:#b00;font-weight:bold}
figure{margin:0.5em 0 1.5em} figure svg{width:100%;height:auto}
figcaption{font-size:0.9em;color:#444} code{font-size:0.9em;color:#555}
table.cap{font-size:13px} table.cap td,table.cap th{padding:0.2em 0.4em}
"""


def _e(x: Any) -> str:
    return html.escape(str(x))


def _num(v: Any, digits: int = 4) -> str:
    if v is None:
        return "—"
    return f"{float(v):.{digits}g}"


def _link(text: str, target: str | None, base: Path | None) -> str:
    if target is None:
        return _e(text)
    href = target
    if base is not None:
        try:
            href = os.path.relpath(os.path.abspath(target), os.path.abspath(base))
        except ValueError:  # another drive on Windows: keep the path as it is
            href = target
    return f"<a href='{_e(href.replace(os.sep, '/'))}'>{_e(text)}</a>"


def _label(name: str) -> tuple[str, str]:
    return LABELS.get(name, (name, ""))


# -- figures ------------------------------------------------------------------------------------

def imr_figure(p: ParameterSpc) -> str | None:
    """I chart (values, centre, control limits, spec limits ±L) over the MR chart of one
    parameter's last points; Western Electric hits in red. None with fewer than 2 points."""
    if p.imr is None or len(p.values) < 2:
        return None
    label, unit = _label(p.parameter)
    x = list(range(p.offset, p.offset + len(p.values)))
    hits = sorted({a["index"] for a in p.alarms if a["chart"] == "I"
                   and a["index"] >= p.offset})
    mr_hits = sorted({a["index"] for a in p.alarms if a["chart"] == "MR"
                      and a["index"] > p.offset})
    imr = p.imr
    mr = [abs(b - a) for a, b in zip(p.values, p.values[1:], strict=False)]
    with plt.rc_context(_RC):
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(WIDTH_IN, 4.2), sharex=True,
                                          gridspec_kw={"height_ratios": (2, 1)})
        top.plot(x, p.values, ".-", ms=2.5, lw=0.5, color="C0", label="value")
        if hits:
            top.plot(hits, [p.values[i - p.offset] for i in hits], "o", ms=4, color="C3",
                     label="Western Electric rule")
        top.axhline(imr.center, color="k", lw=0.8, label="centre")
        top.axhline(imr.i_ucl, color="C2", lw=0.8, label="control limits")
        top.axhline(imr.i_lcl, color="C2", lw=0.8)
        lim = p.capability.limit
        if lim is not None:
            top.axhline(lim, color="C3", ls="--", lw=0.8, label="spec limits")
            top.axhline(-lim, color="C3", ls="--", lw=0.8)
        top.set_ylabel(f"{label}, {unit}")
        top.set_title(f"{p.product} · {p.station} · axis {p.axis}: {label} (I chart)")
        top.legend(loc="upper right", ncol=5, fontsize=8)
        top.grid(alpha=0.3)
        _plain_ticks(top)
        bottom.plot(x[1:], mr, ".-", ms=2.0, lw=0.5, color="C1")
        if mr_hits:
            bottom.plot(mr_hits, [mr[i - p.offset - 1] for i in mr_hits], "o", ms=4,
                        color="C3")
        bottom.axhline(imr.mr_bar, color="k", lw=0.8)
        bottom.axhline(imr.mr_ucl, color="C2", lw=0.8)
        bottom.set_ylabel(f"moving range, {unit}")
        bottom.set_xlabel("current attempt, in start order")
        bottom.grid(alpha=0.3)
        _plain_ticks(bottom)
        fig.tight_layout()
        return _svg(fig)


def xbar_s_marks(p: ParameterSpc) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The subgroups (lot indexes into ``p.subgroup_lots``) the X̄–S chart marks: those where
    a Western Electric rule fires on the X̄ chart, and those whose s is outside its limits."""
    xbar = sorted({int(a["index"]) for a in p.alarms if a["chart"] == "Xbar"})
    s = sorted({int(a["index"]) for a in p.alarms if a["chart"] == "S"})
    return tuple(xbar), tuple(s)


def chart_id(p: ParameterSpc, part: str) -> str:
    """The SVG id of one part of a parameter's chart (``xbar-means``, ``xbar-hits``, ``s-sds``,
    ``s-hits``): unique on the page, so a reader (or a test) can find the marked points."""
    return f"{_anchor(p)}-{part}"


def _lot_ticks(ax: Any, x: list[int], lots: tuple[str, ...]) -> None:
    # every lot's name would be an unreadable smear past a few dozen lots: label evenly spaced
    # ones, always the first and the last
    step = max(1, -(-len(x) // MAX_LOT_LABELS))
    shown = sorted({*range(0, len(x), step), len(x) - 1})
    ax.set_xticks([x[i] for i in shown], [lots[i] for i in shown], rotation=30, ha="right")


def xbar_s_figure(p: ParameterSpc) -> str | None:
    """X̄ chart (lot means, grand mean, control limits) over the S chart (lot standard
    deviations, centre, limits) of one parameter, one point per lot in start order, in the
    parameter's unit; X̄ points where a Western Electric rule fires and s points outside their
    limits in red. Limits are per lot (lots may differ in size), drawn as steps. None with
    fewer than 2 lots of 2 or more current attempts."""
    c = p.xbar_s
    if c is None or len(c.means) < 2:
        return None
    label, unit = _label(p.parameter)
    start = max(0, len(c.means) - PLOT_POINTS)
    x = list(range(start, len(c.means)))
    lots = p.subgroup_lots[start:]
    xbar_hits, s_hits = (tuple(i for i in marks if i >= start) for marks in xbar_s_marks(p))
    with plt.rc_context(_RC):
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(WIDTH_IN, 4.6), sharex=True,
                                          gridspec_kw={"height_ratios": (2, 1)})
        (means,) = top.plot(x, c.means[start:], ".-", ms=4, lw=0.6, color="C0",
                            label="lot mean")
        means.set_gid(chart_id(p, "xbar-means"))
        if xbar_hits:
            (hits,) = top.plot(xbar_hits, [c.means[i] for i in xbar_hits], "o", ms=5,
                               color="C3", label="Western Electric rule")
            hits.set_gid(chart_id(p, "xbar-hits"))
        top.axhline(c.grand_mean, color="k", lw=0.8, label="centre")
        top.step(x, c.xbar_ucl[start:], where="mid", color="C2", lw=0.8,
                 label="control limits")
        top.step(x, c.xbar_lcl[start:], where="mid", color="C2", lw=0.8)
        top.set_ylabel(f"lot mean, {unit}")
        top.set_title(f"{p.product} · {p.station} · axis {p.axis}: {label} (X̄–S chart)")
        top.legend(loc="upper right", ncol=4, fontsize=8)
        top.grid(alpha=0.3)
        _plain_ticks(top)
        (sds,) = bottom.plot(x, c.sds[start:], ".-", ms=3, lw=0.6, color="C1")
        sds.set_gid(chart_id(p, "s-sds"))
        if s_hits:
            (beyond,) = bottom.plot(s_hits, [c.sds[i] for i in s_hits], "o", ms=5, color="C3")
            beyond.set_gid(chart_id(p, "s-hits"))
        bottom.step(x, c.s_center[start:], where="mid", color="k", lw=0.8)
        bottom.step(x, c.s_ucl[start:], where="mid", color="C2", lw=0.8)
        bottom.step(x, c.s_lcl[start:], where="mid", color="C2", lw=0.8)
        bottom.set_ylabel(f"lot sd, {unit}")
        bottom.set_xlabel("lot, in start order")
        bottom.grid(alpha=0.3)
        _plain_ticks(bottom)
        _lot_ticks(bottom, x, lots)
        fig.tight_layout()
        return _svg(fig)


def yield_figure(report: SpcReport) -> str | None:
    """Yield and first-pass yield per product, as bars in %."""
    if not report.yields:
        return None
    names = [y.product for y in report.yields]
    ys = [100.0 * (y.summary.yield_fraction or 0.0) for y in report.yields]
    fs = [100.0 * (y.summary.first_pass_yield or 0.0) for y in report.yields]
    with plt.rc_context(_RC):
        fig, ax = plt.subplots(figsize=(WIDTH_IN, 2.4))
        pos = list(range(len(names)))
        width = min(0.4, 0.12 * max(len(names), 2))
        ax.bar([i - width / 2 for i in pos], ys, width=width, label="yield")
        ax.bar([i + width / 2 for i in pos], fs, width=width, label="first-pass yield")
        ax.set_xlim(-0.75, len(names) - 0.25)
        ax.set_xticks(pos, names)
        ax.set_ylim(0, 100)
        ax.set_ylabel("%")
        ax.legend(loc="lower right")
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        return _svg(fig)


def health_figure(h: StationHealth) -> str:
    """One panel per health series of a station, with its limit and first drift alarm."""
    with plt.rc_context(_RC):
        fig, panels = plt.subplots(len(h.series), 1, figsize=(WIDTH_IN, 2.0 * len(h.series)),
                                   squeeze=False)
        for ax, s in zip(panels[:, 0], h.series, strict=True):
            _health_panel(ax, s)
        fig.suptitle(f"Station {h.station}: health over time", fontsize=10)
        fig.tight_layout()
        return _svg(fig)


def _health_panel(ax: Any, s: HealthSeries) -> None:
    label, unit = _label(s.name)
    ax.plot(range(len(s.values)), s.values, ".-", ms=2.5, lw=0.5, color="C0")
    if s.drift.target is not None:
        ax.axhline(s.drift.target, color="k", lw=0.8)
    if s.limit is not None:
        ax.axhline(s.limit, color="C3", ls="--", lw=0.8)
        ax.axhline(-s.limit, color="C3", ls="--", lw=0.8)
    if s.drift.first_alarm is not None:
        ax.axvline(s.drift.first_alarm, color="C3", lw=1.0)
        ax.annotate("drift alarm", (s.drift.first_alarm, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(3, -12), textcoords="offset points", color="C3", fontsize=8)
    ax.set_ylabel(f"{label}, {unit}", fontsize=8)
    ax.set_xlabel("attempt, in start order" if s.per == "attempt" else "lot, in start order")
    ax.grid(alpha=0.3)
    _plain_ticks(ax)


# -- page ---------------------------------------------------------------------------------------

def _figure(svg: str | None, caption: str) -> str:
    if svg is None:
        return ""
    return f"<figure>{svg}<figcaption>{_e(caption)}</figcaption></figure>"


def _capability_table(report: SpcReport) -> str:
    rows = ["<table class='cap'><tr><th class='l'>product</th><th class='l'>station</th>"
            "<th>axis</th>"
            "<th class='l'>parameter</th><th>limit ±</th><th>n</th><th>mean</th><th>sd</th>"
            "<th>Cp</th><th>Cpk</th><th>Cpk 95 %</th><th>Ppk</th><th>alarms</th></tr>"]
    for p in report.parameters:
        c = p.capability
        ci = "—" if c.cpk_ci95 is None else f"{c.cpk_ci95[0]:.3g} … {c.cpk_ci95[1]:.3g}"
        low = " class='low'" if c.cpk is not None and c.cpk < CPK_TARGET else ""
        n_al = len(p.alarms)
        rows.append(
            f"<tr><td class='l'>{_e(p.product)}</td><td class='l'>{_e(p.station)}</td>"
            f"<td>{_e(p.axis)}</td><td class='l'><a href='#{_anchor(p)}'>"
            f"{_e(_label(p.parameter)[0])}</a> ({_e(_label(p.parameter)[1])})</td>"
            f"<td>{_num(c.limit)}</td><td>{c.n}</td><td>{_num(c.mean)}</td>"
            f"<td>{_num(c.sd)}</td><td>{_num(c.cp, 3)}</td><td{low}>{_num(c.cpk, 3)}</td>"
            f"<td>{ci}</td><td>{_num(c.ppk, 3)}</td>"
            f"<td{' class=alarm' if n_al else ''}>{n_al}</td></tr>")
    rows.append("</table>")
    return "".join(rows)


def _anchor(p: ParameterSpc) -> str:
    raw = f"imr-{p.product}-{p.station}-{p.axis}-{p.parameter}"
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in raw)


def _xbar_s_section(p: ParameterSpc, label: str) -> str:
    svg = xbar_s_figure(p)
    if svg is None:
        n = len(p.subgroup_lots)
        return (f"<p class='noxbar'>No X̄–S chart of {_e(label)}: it needs at least two lots "
                f"with two or more current attempts each, and {n} "
                f"{'lot has' if n == 1 else 'lots have'} that.</p>")
    n = len(p.subgroup_lots)
    shown = "" if n <= PLOT_POINTS else f" (the last {PLOT_POINTS} of {n} lots)"
    return _figure(svg, f"X̄–S chart of {label}, one point per lot{shown}: lot means with the "
                   "grand mean and control limits x̿ ± 3σ̂/√n, lot standard deviations with "
                   "c4·σ̂ and its limits (σ̂ = mean of s/c4; limits per lot size), Western "
                   "Electric hits and s outside its limits in red.")


def _alarm_list(p: ParameterSpc, report: SpcReport, base: Path | None, most: int = 20) -> str:
    if not p.alarms:
        return "<p>No Western Electric rule fired.</p>"
    items = []
    for a in p.alarms[-most:]:
        who = (_link(a["unit"], report.unit_pages.get(f"{p.product}/{a['unit']}"), base)
               if a["unit"] else "")
        lot = _link(a["lot"], report.lot_pages.get(f"{p.product}/{a['lot']}"), base)
        items.append(f"<li>{_e(a['chart'])} chart, rule {a['rule']} at point {a['index']}: "
                     f"{who} lot {lot}</li>")
    more = len(p.alarms) - len(items)
    noun = "alarm" if len(p.alarms) == 1 else "alarms"
    head = f"<p>{len(p.alarms)} {noun}{f', the last {len(items)}' if more else ''}:</p>"
    return f"{head}<ul>{''.join(items)}</ul>"


def _pct(f: float | None) -> str:
    return "—" if f is None else f"{100.0 * f:.1f} %"


def _yield_table(report: SpcReport) -> str:
    rows = ["<table><tr><th class='l'>product</th><th>units</th><th>PASS now</th>"
            "<th>yield</th><th>first attempt known</th><th>PASS first time</th>"
            "<th>first-pass yield</th></tr>"]
    for y in report.yields:
        s = y.summary
        rows.append(f"<tr><td class='l'>{_e(y.product)}</td><td>{s.n_units}</td>"
                    f"<td>{s.n_pass}</td><td>{_pct(s.yield_fraction)}</td>"
                    f"<td>{s.n_first_units}</td><td>{s.n_first_pass}</td>"
                    f"<td>{_pct(s.first_pass_yield)}</td></tr>")
    rows.append("</table>")
    return "".join(rows)


def _health_section(h: StationHealth, report: SpcReport, base: Path | None) -> str:
    rows = ["<table><tr><th class='l'>series</th><th>points</th><th>target</th>"
            "<th>σ</th><th>limit ±</th><th class='l'>drift alarm (CUSUM)</th></tr>"]
    for s in h.series:
        label, unit = _label(s.name)
        first = s.drift.first_alarm
        if first is None:
            alarm = "none"
        else:
            where = s.labels[first]
            lot = s.lots[first]
            alarm = (f"<span class='alarm'>{'up' if s.drift.direction > 0 else 'down'}"
                     f"</span> at {_e(where)}, lot "
                     f"{_link(lot, _lot_page(report, lot), base)}")
        target = ("self-starting" if s.drift.target is None else _num(s.drift.target))
        sigma = ("self-starting" if s.drift.sigma is None else _num(s.drift.sigma))
        rows.append(f"<tr><td class='l'>{_e(label)} ({_e(unit)})</td><td>{len(s.values)}</td>"
                    f"<td>{target}</td><td>{sigma}</td>"
                    f"<td>{_num(s.limit)}</td><td class='l'>{alarm}</td></tr>")
    rows.append("</table>")
    return (f"<h3>Station {_e(h.station)}</h3>{''.join(rows)}"
            + _figure(health_figure(h), f"Station {h.station}: health series in start order; "
                      "red dashed: the limit, red line: the first CUSUM drift alarm."))


def _lot_page(report: SpcReport, lot: str) -> str | None:
    for key, page in report.lot_pages.items():
        if key.split("/", 1)[1] == lot:
            return page
    return None


def dashboard_html(report: SpcReport, base: Path | None = None,
                   generated: dt.datetime | None = None) -> str:
    """The dashboard page; links are relative to ``base`` (the folder the page is written to)
    when given, else the passports' paths as recorded."""
    when = (generated or dt.datetime.now(dt.UTC)).strftime("%Y-%m-%d %H:%M:%S UTC")
    sel = ", ".join(f"{k} {v}" for k, v in (("product", report.product),
                                            ("station", report.station)) if v) or "everything"
    if report.since_utc_ms is not None:
        since = dt.datetime.fromtimestamp(report.since_utc_ms / 1000.0, dt.UTC)
        sel += f", since {since:%Y-%m-%d %H:%M} UTC"
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>SPC dashboard</title><style>{_STYLE}</style></head><body>",
        "<h1>SPC dashboard</h1>",
        f"<p>{report.n_records} attempt records, {report.n_units} units; selection: "
        f"{_e(sel)}; generated {when}. Capability and charts use each unit's current (latest) "
        "attempt, in start order; station health uses every attempt.</p>",
        "<h2>Capability</h2>",
        f"<p>Against the spec's symmetric limits ±L. Cp and Cpk use the within-σ (MR̄/d2), "
        f"Ppk the overall sd; Cpk below {CPK_TARGET} is marked.</p>",
        _capability_table(report),
        "<h2>Yield</h2>", _yield_table(report),
        _figure(yield_figure(report), "Yield (current attempt PASS) and first-pass yield "
                "(attempt 1 PASS) per product."),
        "<h2>Station health</h2>",
        *(_health_section(h, report, base) for h in report.health),
        "<h2>Control charts</h2>"]
    for p in report.parameters:
        label = _label(p.parameter)[0]
        parts.append(f"<h3 id='{_anchor(p)}'>{_e(p.product)} · {_e(p.station)} · axis "
                     f"{_e(p.axis)}: {_e(label)}</h3>")
        shown = "" if p.offset == 0 else f" (the last {len(p.values)} of {p.capability.n})"
        parts.append(_figure(imr_figure(p), f"I-MR chart of {label}{shown}: centre and "
                             "control limits (x̄ ± 2.66·MR̄, MR̄ and 3.267·MR̄), spec limits "
                             "dashed, Western Electric hits in red."))
        parts.append(_xbar_s_section(p, label))
        parts.append(_alarm_list(p, report, base))
    lots = sorted(report.lot_pages.items())
    if lots:
        parts.append("<h2>Lots</h2><ul>")
        parts.extend(f"<li>{_link(key, page, base)}</li>" for key, page in lots)
        parts.append("</ul>")
    parts.append("</body></html>")
    return "".join(parts)


def write_dashboard(report: SpcReport, path: Path) -> None:
    """Write the dashboard to ``path`` (links relative to its folder), via a temporary file
    renamed into place so a reader never sees half a page."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = dashboard_html(report, base=path.parent)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
