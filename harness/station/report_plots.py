"""The figures of a unit's report, as inline SVG sized for a page about 900 px wide: raw codes
against the table angle with the fitted curve and its residuals, the convergence of each
fitted parameter in its own unit, and each run's parameters against the pooled value."""

from __future__ import annotations

import io
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no display on a station PC service or in CI
import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import ScalarFormatter

from harness.station.report_labels import PARAMETERS

#: Figure width in inches; at the page's 900 px this shows 10-point text at about 14 px.
WIDTH_IN = 9.0
_RC: dict[Any, Any] = {"font.size": 10.0, "axes.titlesize": 10.0, "axes.labelsize": 10.0,
       "xtick.labelsize": 9.0, "ytick.labelsize": 9.0, "legend.fontsize": 9.0,
       "svg.fonttype": "none"}


def _svg(fig: Figure) -> str:
    """Inline SVG: vector output stays sharp at any zoom, the page stays self-contained."""
    buf = io.StringIO()
    fig.savefig(buf, format="svg")
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]


def _run_label(run: dict[str, Any]) -> str:
    return f"run {int(run['run'])}"


def _plain_ticks(ax: Axes) -> None:
    # an offset ("−3.5e−1 + 1e−4") hides the value an engineer compares with the table
    ax.yaxis.set_major_formatter(ScalarFormatter(useOffset=False))


def _parameter_panel(ax: Axes, label: str, unit: str, xlabel: str) -> None:
    """Title, axis labels, plain ticks and grid of one parameter's panel."""
    ax.set_title(label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"{label}, {unit}")
    _plain_ticks(ax)
    ax.grid(alpha=0.3)


def codes_figure(axis: str, entry: dict[str, Any]) -> str | None:
    """Mean ADC code per position against the read-back angle, every run, with the fitted
    curve of the first run; below, every run's residuals in mm/s². None when the passport
    carries no codes (written before they were recorded)."""
    runs = [r for r in entry["runs"] if r.get("code") and r.get("angle_deg")]
    if not runs:
        return None
    with plt.rc_context(_RC):
        fig, (top, bottom) = plt.subplots(
            2, 1, figsize=(WIDTH_IN, 5.4), sharex=True, gridspec_kw={"height_ratios": (2, 1)})
        for i, run in enumerate(runs):
            first = i == 0
            top.plot(run["angle_deg"], run["code"], "o", ms=3.0 if first else 2.0,
                     color=f"C{i}", alpha=1.0 if first else 0.35,
                     label=f"{_run_label(run)}, measured")
        ref = runs[0]
        k = ref["scale_mps2_per_code"]
        fitted = [c - r / k for c, r in zip(ref["code"], ref["residuals_mps2"], strict=True)]
        top.plot(ref["angle_deg"], fitted, "-", color="k", lw=1.0,
                 label=f"{_run_label(ref)}, fitted model")
        top.set_ylabel("mean ADC code")
        top.set_title(f"Axis {axis}: ADC code against table angle")
        top.legend(loc="lower right", ncol=2)  # codes rise with the angle: that corner is free
        top.grid(alpha=0.3)
        for i, run in enumerate(runs):
            bottom.plot(run["angle_deg"], [r * 1e3 for r in run["residuals_mps2"]], ".-",
                        ms=2.5, lw=0.6, color=f"C{i}", label=_run_label(run))
        bottom.axhline(0.0, color="k", lw=0.6)
        bottom.set_xlabel("table angle (read back), °")
        bottom.set_ylabel("residual, mm/s²")
        bottom.legend(loc="upper right", ncol=len(runs))
        bottom.grid(alpha=0.3)
        fig.tight_layout()
        return _svg(fig)


def convergence_figure(axis: str, entry: dict[str, Any]) -> str | None:
    """Per parameter, each run's estimate after the first n measurements, with the band of
    final value ± tolerance that the convergence check uses; the y range is cut to the bands
    so the first, wildly uncertain estimates leave the panel."""
    # per_run is parallel to runs: pair them before dropping runs without a trace, so each
    # line carries its own run's number
    per_run = [(run, c) for run, c in zip(entry["runs"], entry["convergence"]["per_run"],
                                          strict=False) if c.get("trace")]
    if not per_run:
        return None
    converged_at = entry["convergence"].get("converged_at")
    with plt.rc_context(_RC):
        fig, panels = plt.subplots(1, 3, figsize=(WIDTH_IN, 3.1))
        for ax, (name, label, unit) in zip(panels, PARAMETERS, strict=True):
            lows: list[float] = []
            highs: list[float] = []
            for i, (run, conv) in enumerate(per_run):
                trace, tol = conv["trace"].get(name), conv["tolerance"].get(name)
                final = conv["final"].get(name)
                if not trace or tol is None or final is None:
                    continue
                ax.plot(conv["n_rows"], [float("nan") if v is None else v for v in trace],
                        "-", lw=1.0, color=f"C{i}", label=_run_label(run))
                ax.axhspan(final - tol, final + tol, color=f"C{i}", alpha=0.12, lw=0)
                lows.append(final - 4.0 * tol)
                highs.append(final + 4.0 * tol)
            if lows:
                ax.set_ylim(min(lows), max(highs))
            if converged_at is not None:
                ax.axvline(converged_at, color="k", ls="--", lw=0.8)
            _parameter_panel(ax, label, unit, "measurements used")
        fig.suptitle(f"Axis {axis}: convergence of the estimates", fontsize=10)
        fig.tight_layout()
        handles, labels = panels[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="upper center", ncol=max(len(labels), 1),
                   bbox_to_anchor=(0.5, 0.0))
        return _svg(fig)


def runs_figure(axis: str, entry: dict[str, Any]) -> str:
    """Per parameter, each run's value ± u against the pooled value ± its u (grey band)."""
    pooled = entry["pooled"]
    runs = entry["runs"]
    with plt.rc_context(_RC):
        fig, panels = plt.subplots(1, 3, figsize=(WIDTH_IN, 2.8))
        for ax, (name, label, unit) in zip(panels, PARAMETERS, strict=True):
            p, pu = pooled[name], pooled[name + "_u"]
            ax.axhspan(p - pu, p + pu, color="0.6", alpha=0.3, lw=0)
            ax.axhline(p, color="0.3", lw=0.8)
            for i, r in enumerate(runs):
                ax.errorbar([int(r["run"])], [r[name]], yerr=[r[name + "_u"]], fmt="o",
                            ms=4, capsize=3, color=f"C{i}")
            numbers = [int(r["run"]) for r in runs]
            ax.set_xticks(numbers)
            ax.set_xlim(min(numbers) - 0.5, max(numbers) + 0.5)
            _parameter_panel(ax, label, unit, "run")
        fig.suptitle(f"Axis {axis}: each run against the pooled value", fontsize=10)
        fig.tight_layout()
        return _svg(fig)
