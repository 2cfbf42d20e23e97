"""Statistical process control, pure numerics: control charts, Western Electric rules, process
capability with confidence intervals, yield, and a CUSUM drift alarm.

Every function takes plain sequences of floats (in whatever unit the caller's series has: the
results carry the same unit) and returns a frozen dataclass with ``to_dict`` (JSON-ready: no
NaN or infinity, an undefined number is ``None``).

Constants are computed from their definitions for normal data, not copied from tables:

* individuals / moving range (moving ranges of two): d2 = E|Z1 − Z2| = 2/√π ≈ 1.128,
  d3 = sd|Z1 − Z2| = √(2 − 4/π) ≈ 0.853; the I chart is x̄ ± E2·MR̄ with E2 = 3/d2 ≈ 2.66 and
  the MR chart's UCL is D4·MR̄ with D4 = 1 + 3·d3/d2 ≈ 3.267 (its LCL, D3 = 0);
* X̄–S (subgroups of n): c4(n) = √(2/(n−1))·Γ(n/2)/Γ((n−1)/2), A3 = 3/(c4·√n),
  B3 = max(0, 1 − 3·√(1 − c4²)/c4), B4 = 1 + 3·√(1 − c4²)/c4.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import special, stats

#: d2 for moving ranges of two: E|Z1 − Z2| for independent standard normals.
D2_PAIR = 2.0 / math.sqrt(math.pi)
#: d3 for moving ranges of two: the standard deviation of |Z1 − Z2|.
D3_PAIR = math.sqrt(2.0 - 4.0 / math.pi)
#: Individuals chart limits: x̄ ± E2·MR̄ (3σ with σ̂ = MR̄/d2).
E2 = 3.0 / D2_PAIR
#: Moving-range chart upper limit: D4·MR̄.
D4_PAIR = 1.0 + 3.0 * D3_PAIR / D2_PAIR
#: Two-sided 95 % normal quantile used by every interval here.
Z_975 = float(stats.norm.ppf(0.975))


def _f(value: float | np.floating | None) -> float | None:
    """A JSON-safe float: None for an undefined (NaN or infinite) number."""
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def _dict(obj: object) -> dict[str, object]:
    """asdict with tuples as lists (JSON arrays) and non-finite floats as None."""
    def clean(v: object) -> object:
        if isinstance(v, float):
            return _f(v)
        if isinstance(v, (tuple, list)):
            return [clean(x) for x in v]
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        return v
    out = clean(asdict(obj))  # type: ignore[call-overload]
    assert isinstance(out, dict)
    return out


# -- constants ---------------------------------------------------------------------------------

def c4(n: int) -> float:
    """c4(n) = E[s]/σ for a sample of n normal values (n ≥ 2), from the gamma function."""
    if n < 2:
        raise ValueError(f"c4 needs a subgroup size of at least 2, got {n}")
    return math.sqrt(2.0 / (n - 1)) * math.exp(special.gammaln(n / 2.0)
                                               - special.gammaln((n - 1) / 2.0))


def a3(n: int) -> float:
    """A3(n): X̄ chart limits x̿ ± A3·s̄ for subgroups of n."""
    return 3.0 / (c4(n) * math.sqrt(n))


def b3(n: int) -> float:
    """B3(n): S chart lower limit B3·s̄ (zero below n = 6)."""
    c = c4(n)
    return max(0.0, 1.0 - 3.0 * math.sqrt(1.0 - c * c) / c)


def b4(n: int) -> float:
    """B4(n): S chart upper limit B4·s̄."""
    c = c4(n)
    return 1.0 + 3.0 * math.sqrt(1.0 - c * c) / c


def moving_range_dof(n: int) -> float:
    """Effective degrees of freedom ν of σ̂ = MR̄/d2 from n individual values (n ≥ 2).

    Var(σ̂)/σ² is exact for independent normal values: the n − 1 moving ranges have variance
    d3²·σ², and neighbours (sharing one value, correlation −½ between the differences) have
    covariance (4/π)(√¾ + π/12)·σ² − d2²·σ²; ν is then 1/(2·Var(σ̂/σ)), the degrees of
    freedom of a chi-square estimate with the same relative variance (about 0.6·(n − 1))."""
    if n < 2:
        raise ValueError(f"a moving range needs at least 2 values, got {n}")
    k = n - 1
    cov_neighbour = (4.0 / math.pi) * (math.sqrt(0.75) + math.pi / 12.0) - D2_PAIR ** 2
    var_mr_bar = (k * D3_PAIR ** 2 + 2.0 * (k - 1) * cov_neighbour) / (k * k)
    rel_var = var_mr_bar / D2_PAIR ** 2
    return 1.0 / (2.0 * rel_var)


# -- Western Electric rules ---------------------------------------------------------------------

@dataclass(frozen=True)
class RuleHit:
    """A Western Electric rule firing at ``index`` (the point that completes the pattern) on
    ``side`` +1 (above the centre line) or −1 (below)."""

    rule: int
    index: int
    side: int

    def to_dict(self) -> dict[str, object]:
        return _dict(self)


def _window_count(flags: NDArray[np.bool_], width: int) -> NDArray[np.int64]:
    """Number of true flags in the window of ``width`` ending at each index (shorter at the
    start)."""
    c = np.concatenate(([0], np.cumsum(flags, dtype=np.int64)))
    idx = np.arange(1, flags.size + 1)
    return np.asarray(c[idx] - c[np.maximum(idx - width, 0)], dtype=np.int64)


def western_electric(z: Sequence[float] | NDArray[np.float64]) -> tuple[RuleHit, ...]:
    """The four Western Electric zone rules on standardized values z = (x − centre)/σ:

    1. one point beyond 3σ;
    2. two of three consecutive points beyond 2σ on the same side;
    3. four of five consecutive points beyond 1σ on the same side;
    4. eight consecutive points on the same side of the centre line.

    A rule fires at the index of the point that completes its pattern, and only when that point
    is itself part of it (beyond the zone, on that side), so a run of outliers is not counted
    again at each later point that only carries the pattern's window. NaN values are never
    beyond any zone. Sorted by index, then rule."""
    arr = np.asarray(z, dtype=float)
    arr = np.where(np.isfinite(arr), arr, 0.0)
    hits: list[RuleHit] = []
    for side in (1, -1):
        s = side * arr
        beyond3 = s > 3.0
        for i in np.flatnonzero(beyond3):
            hits.append(RuleHit(1, int(i), side))
        for rule, zone, need, width in ((2, 2.0, 2, 3), (3, 1.0, 4, 5)):
            flags = s > zone
            fire = flags & (_window_count(flags, width) >= need)
            for i in np.flatnonzero(fire):
                hits.append(RuleHit(rule, int(i), side))
        pos = s > 0.0
        run8 = _window_count(pos, 8) >= 8
        for i in np.flatnonzero(run8):
            hits.append(RuleHit(4, int(i), side))
    return tuple(sorted(hits, key=lambda h: (h.index, h.rule, -h.side)))


# -- charts -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class IMRChart:
    """Individuals and moving-range chart of n values (unit of the values): centre x̄, σ̂ =
    MR̄/d2, I limits x̄ ± E2·MR̄, MR UCL D4·MR̄; ``rules`` the Western Electric hits on the I
    chart; ``mr_beyond`` the indexes (into the values: moving range i ends at value i) where a
    moving range exceeds its UCL."""

    n: int
    center: float
    mr_bar: float
    sigma_within: float
    i_ucl: float
    i_lcl: float
    mr_ucl: float
    rules: tuple[RuleHit, ...]
    mr_beyond: tuple[int, ...]

    def to_dict(self) -> dict[str, object]:
        return _dict(self)


def imr_chart(values: Sequence[float] | NDArray[np.float64]) -> IMRChart:
    """I-MR chart of values in time order (at least 2, all finite)."""
    x = np.asarray(values, dtype=float)
    if x.size < 2 or not np.all(np.isfinite(x)):
        raise ValueError("an I-MR chart needs at least 2 finite values")
    mr = np.abs(np.diff(x))
    mr_bar = float(mr.mean())
    center = float(x.mean())
    sigma = mr_bar / D2_PAIR
    z = (x - center) / sigma if sigma > 0 else np.zeros_like(x)
    mr_ucl = D4_PAIR * mr_bar
    beyond = tuple(int(i) + 1 for i in np.flatnonzero(mr > mr_ucl)) if mr_bar > 0 else ()
    return IMRChart(n=int(x.size), center=center, mr_bar=mr_bar, sigma_within=sigma,
                    i_ucl=center + E2 * mr_bar, i_lcl=center - E2 * mr_bar, mr_ucl=mr_ucl,
                    rules=western_electric(z), mr_beyond=beyond)


@dataclass(frozen=True)
class XbarSChart:
    """X̄–S chart of k subgroups (sizes may differ; each ≥ 2). σ̂ is the mean of s_i/c4(n_i);
    per subgroup the X̄ limits are x̿ ± 3σ̂/√n_i, the S chart's centre c4(n_i)·σ̂ and its
    limits (c4 ∓ 3·√(1 − c4²))·σ̂ — for equal sizes exactly x̿ ± A3·s̄, B3·s̄ and B4·s̄.
    ``rules`` are the Western Electric hits on the X̄ chart (index = subgroup), ``s_beyond``
    the subgroups whose s is outside its limits."""

    sizes: tuple[int, ...]
    means: tuple[float, ...]
    sds: tuple[float, ...]
    grand_mean: float
    s_bar: float
    sigma: float
    xbar_ucl: tuple[float, ...]
    xbar_lcl: tuple[float, ...]
    s_center: tuple[float, ...]
    s_ucl: tuple[float, ...]
    s_lcl: tuple[float, ...]
    rules: tuple[RuleHit, ...]
    s_beyond: tuple[int, ...]

    def to_dict(self) -> dict[str, object]:
        return _dict(self)


def xbar_s_chart(subgroups: Sequence[Sequence[float]]) -> XbarSChart:
    """X̄–S chart of subgroups in time order (at least 2 subgroups of at least 2 values)."""
    groups = [np.asarray(g, dtype=float).ravel() for g in subgroups]
    sizes = np.array([g.size for g in groups], dtype=np.int64)
    values = np.concatenate(groups) if groups else np.zeros(0)
    return xbar_s_chart_flat(values, sizes)


def _subgroup_moments(values: NDArray[np.float64],
                      sizes: NDArray[np.int64]) -> tuple[NDArray[np.float64],
                                                         NDArray[np.float64]]:
    """Each subgroup's mean and sample standard deviation (n − 1) of ``values`` laid end to
    end in subgroups of ``sizes``. The subgroups of one size are reduced as the rows of one
    matrix: numpy sums a row exactly as it sums the same values alone, so every number equals
    ``g.mean()`` and ``g.std(ddof=1)`` of its subgroup to the last bit, without a numpy call
    per subgroup (thousands of lots)."""
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.int64)
    means = np.empty(sizes.size)
    sds = np.empty(sizes.size)
    for n in np.unique(sizes).tolist():
        which = np.flatnonzero(sizes == n)
        rows = values[starts[which, None] + np.arange(n)]
        means[which] = rows.mean(axis=1)
        sds[which] = rows.std(axis=1, ddof=1)
    return means, sds


def xbar_s_chart_flat(values: Sequence[float] | NDArray[np.float64],
                      sizes: Sequence[int] | NDArray[np.int64]) -> XbarSChart:
    """:func:`xbar_s_chart` of subgroups given as their values laid end to end in time order
    (``values``, the values' unit) and the number of values in each (``sizes``): at least 2
    subgroups of at least 2 finite values."""
    x = np.asarray(values, dtype=float).ravel()
    n_i = np.asarray(sizes, dtype=np.int64).ravel()
    if (n_i.size < 2 or np.any(n_i < 2) or int(n_i.sum()) != x.size
            or not np.all(np.isfinite(x))):
        raise ValueError("an X̄–S chart needs at least 2 subgroups of at least 2 finite values")
    means, sds = _subgroup_moments(x, n_i)
    c4_of = {n: c4(n) for n in np.unique(n_i).tolist()}
    c4s = np.array([c4_of[n] for n in n_i.tolist()])
    sigma = float(np.mean(sds / c4s))
    grand = float(np.sum(means * n_i) / np.sum(n_i))
    half = 3.0 * sigma / np.sqrt(n_i)
    spread = 3.0 * np.sqrt(1.0 - c4s ** 2)
    s_center = c4s * sigma
    s_ucl = (c4s + spread) * sigma
    s_lcl = np.maximum(0.0, c4s - spread) * sigma
    z = (means - grand) / (sigma / np.sqrt(n_i)) if sigma > 0 else np.zeros_like(means)
    beyond = np.flatnonzero((sds > s_ucl) | (sds < s_lcl)) if sigma > 0 else np.array([], int)
    return XbarSChart(
        sizes=tuple(n_i.tolist()), means=tuple(means.tolist()), sds=tuple(sds.tolist()),
        grand_mean=grand, s_bar=float(sds.mean()), sigma=sigma,
        xbar_ucl=tuple((grand + half).tolist()), xbar_lcl=tuple((grand - half).tolist()),
        s_center=tuple(s_center.tolist()), s_ucl=tuple(s_ucl.tolist()),
        s_lcl=tuple(s_lcl.tolist()), rules=western_electric(z),
        s_beyond=tuple(int(i) for i in beyond))


# -- capability ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Capability:
    """Process capability against symmetric spec limits ±``limit`` (LSL = −L, USL = +L), in the
    values' unit; the indices are dimensionless.

    ``sd`` is the overall sample standard deviation (n − 1); ``sigma_within`` the short-term
    σ̂ = MR̄/d2 of the values in time order, with ``nu_within`` effective degrees of freedom.
    Cp = L/(3σ̂), Cpk = (L − |x̄|)/(3σ̂) (within), Pp = L/(3s), Ppk = (L − |x̄|)/(3s)
    (overall). 95 % intervals: Cp's from the chi-square distribution of σ̂ with ν degrees of
    freedom; Cpk's and Ppk's by Bissell's normal approximation (A. F. Bissell, "How reliable is
    your capability index?", Applied Statistics 39(3), 1990, pp. 331–340):
    Ĉ ± z₀.₉₇₅·√(1/(9n) + Ĉ²/(2ν)), ν = n − 1 for Ppk and the moving range's ν for Cpk.
    A number that the data do not define (n < 2, no spread, no limit) is None."""

    n: int
    limit: float | None
    mean: float | None
    sd: float | None
    sigma_within: float | None
    nu_within: float | None
    cp: float | None
    cp_ci95: tuple[float, float] | None
    cpk: float | None
    cpk_ci95: tuple[float, float] | None
    pp: float | None
    ppk: float | None
    ppk_ci95: tuple[float, float] | None

    def to_dict(self) -> dict[str, object]:
        return _dict(self)


def bissell_ci95(index: float, n: int, dof: float) -> tuple[float, float]:
    """Bissell's (1990) 95 % interval of a Cpk-type index estimated from n values with a σ
    estimate of ``dof`` degrees of freedom."""
    half = Z_975 * math.sqrt(1.0 / (9.0 * n) + index * index / (2.0 * dof))
    return (index - half, index + half)


def capability(values: Sequence[float] | NDArray[np.float64],
               limit: float | None) -> Capability:
    """Cp, Cpk, Pp, Ppk and their 95 % intervals of finite values in time order."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    n = int(x.size)
    lim = None if limit is None or not math.isfinite(limit) or limit <= 0 else float(limit)
    if n < 2:
        mean = float(x.mean()) if n else None
        return Capability(n, lim, mean, None, None, None, None, None, None, None, None, None,
                          None)
    mean = float(x.mean())
    sd = float(x.std(ddof=1))
    sigma_w = float(np.abs(np.diff(x)).mean()) / D2_PAIR
    # equal values leave a rounding-level sd (1e-17), not a process spread: count it as none
    tiny = 1e-12 * max(float(np.abs(x).max()), lim or 0.0)
    sd = sd if sd > tiny else 0.0
    sigma_w = sigma_w if sigma_w > tiny else 0.0
    nu = moving_range_dof(n)
    cp = cpk = pp = ppk = None
    cp_ci = cpk_ci = ppk_ci = None
    if lim is not None:
        margin = lim - abs(mean)
        if sigma_w > 0:
            cp = lim / (3.0 * sigma_w)
            cpk = margin / (3.0 * sigma_w)
            # σ̂²·ν/σ² ~ χ²(ν): Cp scales as 1/σ̂
            cp_ci = (cp * math.sqrt(float(stats.chi2.ppf(0.025, nu)) / nu),
                     cp * math.sqrt(float(stats.chi2.ppf(0.975, nu)) / nu))
            cpk_ci = bissell_ci95(cpk, n, nu)
        if sd > 0:
            pp = lim / (3.0 * sd)
            ppk = margin / (3.0 * sd)
            ppk_ci = bissell_ci95(ppk, n, n - 1.0)
    return Capability(n, lim, mean, sd, sigma_w if sigma_w > 0 else None, nu, cp, cp_ci, cpk,
                      cpk_ci, pp, ppk, ppk_ci)


# -- yield --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class YieldSummary:
    """Yield over units: ``yield_fraction`` = units whose current (latest) attempt is PASS over
    all ``n_units``; ``first_pass_yield`` = units whose first attempt is PASS over the
    ``n_first_units`` whose first attempt is known (a selection by date may hold only a unit's
    retest). None without units."""

    n_units: int
    n_pass: int
    yield_fraction: float | None
    n_first_units: int
    n_first_pass: int
    first_pass_yield: float | None

    def to_dict(self) -> dict[str, object]:
        return _dict(self)


def yield_summary(current_verdicts: Sequence[str],
                  first_verdicts: Sequence[str | None]) -> YieldSummary:
    """Yield and first-pass yield from each unit's current verdict and its first attempt's
    verdict (None when the first attempt is not among the data)."""
    if len(current_verdicts) != len(first_verdicts):
        raise ValueError("one current and one first verdict per unit are needed")
    n = len(current_verdicts)
    n_pass = sum(v == "PASS" for v in current_verdicts)
    firsts = [v for v in first_verdicts if v is not None]
    n_first = sum(v == "PASS" for v in firsts)
    return YieldSummary(n, n_pass, n_pass / n if n else None, len(firsts), n_first,
                        n_first / len(firsts) if firsts else None)


# -- drift alarm --------------------------------------------------------------------------------

#: CUSUM reference value k and decision interval h, in units of σ. k = ½ is tuned to a shift of
#: 1σ; h = 5 gives a two-sided in-control average run length of about 470 points (one false
#: alarm per ~470 lots on a steady station: months of production) and about 10 points to
#: signal a sustained 1σ shift (Siegmund's approximation, :func:`siegmund_arl`). h = 4 would
#: halve the false-alarm interval (ARL₀ ≈ 170) for one point less of delay; a creep is caught by
#: the accumulation of many small excesses, where the delay matters little. The self-starting
#: form (the default) keeps these ARLs on short series; its running mean follows a creep only
#: half-way, so a creep still leaves every new point ahead of it (tests: a table zero creeping
#: to its limit over 20 lots with lot-to-lot noise of a tenth of the limit alarms by lot 16).
CUSUM_K = 0.5
CUSUM_H = 5.0


def siegmund_arl(shift: float, k: float = CUSUM_K, h: float = CUSUM_H) -> float:
    """Siegmund's approximation of a one-sided CUSUM's average run length (points) for a mean
    shift of ``shift`` σ: (e^(−2Δb) + 2Δb − 1)/(2Δ²), Δ = shift − k, b = h + 1.166."""
    d = shift - k
    b = h + 1.166
    if abs(d) < 1e-12:
        return b * b
    return (math.exp(-2.0 * d * b) + 2.0 * d * b - 1.0) / (2.0 * d * d)


def two_sided_arl(shift: float, k: float = CUSUM_K, h: float = CUSUM_H) -> float:
    """Average run length of the two-sided CUSUM (both one-sided charts at once)."""
    return 1.0 / (1.0 / siegmund_arl(shift, k, h) + 1.0 / siegmund_arl(-shift, k, h))


@dataclass(frozen=True)
class DriftAlarm:
    """A two-sided tabular CUSUM on a series (``target`` and ``sigma`` in the series' unit;
    ``k_sigma``, ``h_sigma`` in σ). ``method`` ``"cusum"``: target and σ were given;
    ``"self-starting cusum"`` (Hawkins 1987): each point is judged against the mean and sd of
    the points before it, so nothing has to be known or estimated from a baseline, and the
    standardized points are exactly independent N(0, 1) while the process is steady — the
    ARLs below hold from the third point on, however short the series. ``first_alarm`` is the
    index where C⁺ or C⁻ first exceeds h (None: no alarm), ``direction`` +1 upwards, −1
    downwards; ``alarms`` every index past h. ``arl0`` and ``arl_1sigma`` are the design's
    two-sided average run lengths (points)."""

    method: str
    n: int
    target: float | None
    sigma: float | None
    k_sigma: float
    h_sigma: float
    arl0: float
    arl_1sigma: float
    first_alarm: int | None
    direction: int
    alarms: tuple[int, ...]

    @property
    def alarmed(self) -> bool:
        return self.first_alarm is not None

    def to_dict(self) -> dict[str, object]:
        return _dict(self)


def self_starting_scores(x: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
    """Hawkins' self-starting standardization (D. M. Hawkins, "Self-starting CUSUM charts for
    location and scale", The Statistician 36, 1987, pp. 299–316): for the point after i ≥ 2
    earlier ones, T = (x − x̄)/s·√(i/(i + 1)) follows Student's t with i − 1 degrees of freedom
    when every point is N(μ, σ²), and U = Φ⁻¹(F_t(T)) is N(0, 1), independent of the other
    U's. The first two points have no score (0). Where the earlier points have no spread the
    score is 0 (nothing to judge against); scores are clipped to ±8."""
    v = np.asarray(x, dtype=float)
    n = v.size
    u = np.zeros(n)
    if n < 3:
        return u
    c = v - v[0]  # centred once: the running sums of squares keep their precision
    s1 = np.cumsum(c)
    s2 = np.cumsum(c * c)
    i = np.arange(2, n, dtype=float)  # the number of earlier points for index 2…n−1
    mean = s1[1:-1] / i
    var = np.maximum((s2[1:-1] - i * mean * mean) / (i - 1.0), 0.0)
    sd = np.sqrt(var)
    scale = float(np.abs(c).max()) or 1.0
    ok = sd > 1e-12 * scale
    t = np.zeros_like(sd)
    t[ok] = (c[2:][ok] - mean[ok]) / sd[ok] * np.sqrt(i[ok] / (i[ok] + 1.0))
    score = np.zeros_like(sd)
    # Φ⁻¹(F_t) through the survival function on the upper side keeps the tails exact
    pos = ok & (t > 0)
    neg = ok & (t <= 0)
    score[pos] = -stats.norm.ppf(stats.t.sf(t[pos], i[pos] - 1.0))
    score[neg] = stats.norm.ppf(stats.t.cdf(t[neg], i[neg] - 1.0))
    u[2:] = np.clip(score, -8.0, 8.0)
    return u


def cusum_drift(series: Sequence[float] | NDArray[np.float64], *, target: float | None = None,
                sigma: float | None = None, k: float = CUSUM_K,
                h: float = CUSUM_H) -> DriftAlarm:
    """Two-sided CUSUM drift alarm of a series in time order (NaN points are skipped: the
    indexes returned are those of the input). With ``target`` and ``sigma`` the points are
    standardized by them; without, the chart is self-starting (:func:`self_starting_scores`).
    Fewer than 3 finite points give no alarm."""
    x_all = np.asarray(series, dtype=float)
    keep = np.flatnonzero(np.isfinite(x_all))
    x = x_all[keep]
    n = int(x.size)
    known = target is not None and sigma is not None
    method = "cusum" if known else "self-starting cusum"
    arl0, arl1 = two_sided_arl(0.0, k, h), two_sided_arl(1.0, k, h)
    if n < 3 or (known and not (sigma is not None and sigma > 0)):
        return DriftAlarm(method, n, target, sigma, k, h, arl0, arl1, None, 0, ())
    if known:
        assert target is not None and sigma is not None
        z = (x - target) / sigma
    else:
        z = self_starting_scores(x)
    hi = lo = 0.0
    alarms: list[int] = []
    first: int | None = None
    direction = 0
    for i, zi in enumerate(z.tolist()):  # sequential by nature; a list is faster than numpy here
        hi = max(0.0, hi + zi - k)
        lo = max(0.0, lo - zi - k)
        if hi > h or lo > h:
            alarms.append(int(keep[i]))
            if first is None:
                first = int(keep[i])
                direction = 1 if hi > h else -1
    return DriftAlarm(method, n, target, sigma, k, h, arl0, arl1, first, direction,
                      tuple(alarms))
