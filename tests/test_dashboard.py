"""The dashboard's X̄–S chart: drawn for a parameter whose lots form subgroups, its x axis the
lots, the points it marks exactly the subgroups the computed chart flags; a sentence instead
of the chart where there are fewer than two subgroups."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from typing import Any

import pytest

from benchmarks.bench_spc import simulated_records
from harness.station.dashboard import chart_id, dashboard_html, xbar_s_figure, xbar_s_marks
from harness.station.spc import ParameterSpc, spc_from_records

SVG = "{http://www.w3.org/2000/svg}"


def _records(n_lots: int, lot_size: int = 10, *, seed: int = 4) -> list[dict[str, Any]]:
    """One axis, ``n_lots`` lots of ``lot_size`` units, no retests."""
    return simulated_records(n_lots * lot_size, seed=seed, lot_size=lot_size,
                             retest_fraction=0.0, axes=("X",))


def _shift(records: list[dict[str, Any]], lot: str, name: str, by: float,
           spread: float = 1.0) -> None:
    """Move one lot's values of ``name`` by ``by`` and stretch them about their mean."""
    values = [r["axes"]["X"][name] for r in records if r["lot"] == lot]
    mean = sum(values) / len(values)
    for r in records:
        if r["lot"] == lot:
            v = r["axes"]["X"][name]
            r["axes"]["X"][name] = mean + (v - mean) * spread + by


def _param(records: list[dict[str, Any]], name: str) -> ParameterSpc:
    (p,) = [p for p in spc_from_records(records).parameters if p.parameter == name]
    return p


def _points(svg: str, gid: str) -> list[tuple[float, float]]:
    """The (x, y) of every marker drawn by the line whose SVG id is ``gid``."""
    root = ET.fromstring(svg)
    (group,) = [g for g in root.iter(f"{SVG}g") if g.get("id") == gid]
    return [(float(u.get("x", "nan")), float(u.get("y", "nan")))
            for u in group.iter(f"{SVG}use")]


def _marked_indexes(svg: str, p: ParameterSpc, points: str, hits: str) -> list[int]:
    """Which of the drawn points (by position along the x axis) the red markers sit on."""
    drawn = _points(svg, chart_id(p, points))
    if f'id="{chart_id(p, hits)}"' not in svg:
        return []
    out = []
    for hx, hy in _points(svg, chart_id(p, hits)):
        (i,) = [i for i, (x, y) in enumerate(drawn) if abs(x - hx) < 1e-3 and abs(y - hy) < 1e-3]
        out.append(i)
    return out


def test_a_parameter_with_three_lots_has_its_xbar_s_chart_labelled_with_the_lots() -> None:
    records = _records(3)
    p = _param(records, "bias_mps2")
    svg = xbar_s_figure(p)
    assert svg is not None and p.subgroup_lots == ("L0001", "L0002", "L0003")
    assert len(_points(svg, chart_id(p, "xbar-means"))) == 3
    assert len(_points(svg, chart_id(p, "s-sds"))) == 3
    for lot in p.subgroup_lots:  # svg.fonttype none: tick labels stay text
        assert f">{lot}<" in svg
    page = dashboard_html(spc_from_records(records))
    assert svg[svg.index("<svg"):svg.index(">", svg.index("<svg"))] in page
    assert page.count(f'id="{chart_id(p, "xbar-means")}"') == 1
    assert "No X̄–S chart" not in page


def test_the_marked_points_are_exactly_the_subgroups_the_chart_flags() -> None:
    records = _records(8)
    _shift(records, "L0005", "bias_mps2", 0.3)  # ~ 10 within-lot σ/√n: rule 1 must fire
    _shift(records, "L0003", "bias_mps2", 0.0, spread=5.0)  # and s beyond its UCL
    p = _param(records, "bias_mps2")
    assert p.xbar_s is not None
    flagged = sorted({h.index for h in p.xbar_s.rules})
    beyond = sorted(p.xbar_s.s_beyond)
    assert 4 in flagged and 2 in beyond  # the data do what they were built to
    assert xbar_s_marks(p) == (tuple(flagged), tuple(beyond))
    svg = xbar_s_figure(p)
    assert svg is not None
    assert _marked_indexes(svg, p, "xbar-means", "xbar-hits") == flagged
    assert _marked_indexes(svg, p, "s-sds", "s-hits") == beyond


def test_a_steady_process_marks_nothing() -> None:
    records = _records(6, seed=12)
    p = _param(records, "bias_mps2")
    assert p.xbar_s is not None
    svg = xbar_s_figure(p)
    assert svg is not None
    assert _marked_indexes(svg, p, "xbar-means", "xbar-hits") == \
        sorted({h.index for h in p.xbar_s.rules})
    assert _marked_indexes(svg, p, "s-sds", "s-hits") == sorted(p.xbar_s.s_beyond)


@pytest.mark.parametrize("n_lots", [1, 2])
def test_fewer_than_two_subgroups_is_a_sentence_not_a_chart(n_lots: int) -> None:
    records = _records(n_lots)
    if n_lots == 2:  # the second lot a single unit: not a subgroup
        records = [r for r in records if r["lot"] == "L0001" or r["unit"] == "SN000011"]
    p = _param(records, "bias_mps2")
    assert xbar_s_figure(p) is None
    page = dashboard_html(spc_from_records(records))
    sentences = re.findall(r"<p class='noxbar'>(.*?)</p>", page)
    assert len(sentences) == 3  # bias, scale error, misalignment of axis X
    assert all("1 lot has that" in s for s in sentences), sentences
    assert chart_id(p, "xbar-means") not in page
    assert page.count("<svg") == 3 + 1 + 1  # the I-MR charts, yield, station health
