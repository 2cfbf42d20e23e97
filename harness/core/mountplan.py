"""The mountings a 3-D calibration plan needs: the fewest cube orientations on the tilt table with
which every axis of an assembly is identified in 3-D and meets its target uncertainties.

Every axis of an assembly is read in every run (the plate's channels convert together), so a
set of mountings serves all axes at once: the question is which set. :func:`choose_mountings`
tries the sets of candidate mountings in the order

1. fewest mountings (each is an operator's remount per run and a run of station time),
2. then fewest remounts of the run order (the set repeated ``runs_per_mounting`` times, as the
   station cycles a reversal sequence: A, tilt-x, A, tilt-x),
3. then, among the sets that qualify at that cost, the smallest bounds: the geometric mean of
   the worst axis's bias, scale-error and direction bounds (each relative to the same of the
   other sets, so the units cancel) — the same station time for a better passport; e.g.
   tilt-y + B, whose B reverses x, beats A + tilt-x by 4.4 × in bias u for orthogonal-4,
4. then the candidates' order (the first candidate is the baseline mounting),

and takes the first set with which

- the rows' gravity directions span 3-D (:func:`harness.core.frames.identified_span`; one
  tilt plane never does, whatever the axes: the sensitivity along its tilt axis is unseen);
- every axis's Cramér–Rao bound (:func:`harness.core.fit3d.design_crb_3d` at the nominal axis,
  k0 and zero bias, white noise ``noise_code_std`` codes per position mean, over all runs)
  meets the ``targets`` when given;
- with ``need_negative``, every axis sees s·f ≤ −0.2·g somewhere
  (:data:`harness.core.fit3d.K2_MIN_NEGATIVE_G`: what the fit with K2 needs).

The result says why the smaller sets, the same-sized sets before it and the next larger set
were not taken. :func:`one_axis_at_a_time` is the paper's procedure for comparison: one
mounting per axis with that axis in the tilt plane, four runs each.

Pure: no I/O. Angles in degrees, uncertainties in m/s², ppm and degrees, g in m/s².
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from harness.core.assembly import Assembly
from harness.core.errors import DesignError, IdentifiabilityError, InputError
from harness.core.fit3d import K2_MIN_NEGATIVE_G, Uncertainty3D, design_crb_3d
from harness.core.frames import Mounting3D, identified_span, plan_up_vectors, resolve_mounting3d

FloatArray = npt.NDArray[np.float64]
#: The default candidate mountings, in order of preference (the baseline first).
DEFAULT_CANDIDATES: tuple[str, ...] = ("A", "tilt-x", "tilt-y", "B")
#: The paper's runs per axis.
PAPER_RUNS_PER_AXIS = 4


@dataclass(frozen=True)
class MountingTargets:
    """Target standard uncertainties per axis (None: no target): the bias in m/s², the scale
    error in ppm of k0 and the direction as an RMS angle in degrees."""

    bias_mps2: float | None = None
    scale_error_ppm: float | None = None
    direction_deg: float | None = None

    def __post_init__(self) -> None:
        for name, value in self.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not (math.isfinite(value) and value > 0):
                raise InputError(f"target {name}_u {value!r}: expected a positive number")

    def items(self) -> list[tuple[str, float]]:
        """The given targets as (name, value), in the order bias, scale error, direction."""
        return [(n, float(v)) for n in ("bias_mps2", "scale_error_ppm", "direction_deg")
                if (v := getattr(self, n)) is not None]

    def missed(self, crb: Uncertainty3D) -> list[tuple[str, float, float]]:
        """(name, predicted, target) of every target the bound does not meet."""
        return [(n, getattr(crb, n), t) for n, t in self.items()
                if getattr(crb, n) > t * (1.0 + 1e-9)]

    def to_dict(self) -> dict[str, float]:
        return {f"{n}_u": v for n, v in self.items()}


_UNITS = {"bias_mps2": "m/s²", "scale_error_ppm": "ppm", "direction_deg": "deg"}
_WORDS = {"bias_mps2": "bias", "scale_error_ppm": "scale error", "direction_deg": "direction"}


@dataclass(frozen=True)
class MountingPlan:
    """The chosen mountings: ``mountings`` (names, candidate order), ``runs`` (the run order:
    the set repeated ``runs_per_mounting`` times), ``remounts`` (operator remounts of that
    order, counted as :mod:`harness.core.stationtime` does), per axis the predicted Cramér–Rao
    bound ``crb`` over all runs and ``lowest_g`` (min s·f over the plan, in g), and
    ``reasons``: one line per set that was not taken, and why. ``orientations`` are the
    mountings themselves (for candidates that are not built-ins)."""

    mountings: tuple[str, ...]
    orientations: tuple[Mounting3D, ...]
    runs: tuple[str, ...]
    remounts: int
    runs_per_mounting: int
    crb: Mapping[str, Uncertainty3D]
    lowest_g: Mapping[str, float]
    targets: MountingTargets | None
    need_negative: bool
    reasons: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"mountings": list(self.mountings), "runs": list(self.runs),
                "remounts": self.remounts, "runs_per_mounting": self.runs_per_mounting,
                "crb": {a: u.to_dict() for a, u in self.crb.items()},
                "lowest_g": dict(self.lowest_g),
                "targets": None if self.targets is None else self.targets.to_dict(),
                "need_negative": self.need_negative, "reasons": list(self.reasons)}


@dataclass(frozen=True)
class OneAxisPlan:
    """The paper's procedure: per axis (``axes``, in the assembly's order) the mounting that
    puts it (nearest) into the tilt plane, ``out_of_plane`` its component along that mounting's
    tilt axis (0: exactly in the plane, as the paper assumes), ``runs`` the run order (that
    mounting ``runs_per_axis`` times, axis after axis) and its ``remounts``."""

    axes: tuple[str, ...]
    mountings: tuple[str, ...]
    out_of_plane: tuple[float, ...]
    runs: tuple[str, ...]
    remounts: int
    runs_per_axis: int

    def to_dict(self) -> dict[str, Any]:
        return {"axes": list(self.axes), "mountings": list(self.mountings),
                "out_of_plane": list(self.out_of_plane), "runs": list(self.runs),
                "remounts": self.remounts, "runs_per_axis": self.runs_per_axis}


def remount_count(runs: Sequence[str]) -> int:
    """Operator remounts of a run order: none when every run has the same mounting, else the
    first mounting (the acquisition asks for it) and every change between consecutive runs —
    the count of :func:`harness.core.stationtime.physical_minimum` for that order."""
    if len(set(runs)) <= 1:
        return 0
    return 1 + sum(1 for a, b in itertools.pairwise(runs) if a != b)


# ---------------------------------------------------------------------------------------------


def _per_axis(name: str, value: float | Sequence[float], n: int) -> list[float]:
    values = [value] * n if isinstance(value, (int, float)) else list(value)
    if len(values) != n:
        raise InputError(f"{name}: expected one value or {n} (one per axis), got {len(values)}")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) \
                or not (math.isfinite(v) and v > 0):
            raise InputError(f"{name} {v!r}: expected a positive finite number")
        out.append(float(v))
    return out


def _candidates(candidates: Sequence[Mounting3D | str]) -> list[Mounting3D]:
    if isinstance(candidates, str) or not candidates:
        raise InputError(f"candidates {candidates!r}: expected one or more mountings")
    resolved = [resolve_mounting3d(c) for c in candidates]
    names = [m.name for m in resolved]
    for n in names:
        if names.count(n) > 1:
            raise InputError(f"candidates: mounting {n!r} is given twice")
    return resolved


def _angles(angles_deg: npt.ArrayLike) -> FloatArray:
    try:
        a = np.atleast_1d(np.asarray(angles_deg, dtype=np.float64))
    except (TypeError, ValueError):
        raise InputError("angles_deg: expected table angles in degrees") from None
    if a.ndim != 1 or a.size < 3 or not np.all(np.isfinite(a)):
        raise InputError(f"angles_deg: expected at least 3 finite table angles in degrees, got "
                         f"{a.size}")
    return a


def _label(mountings: Sequence[Mounting3D]) -> str:
    return " + ".join(m.name for m in mountings)


@dataclass(frozen=True)
class _Outcome:
    """One set tried: its per-axis bounds and lowest s·f/g, or why it fails (None: it works)."""

    crb: dict[str, Uncertainty3D]
    lowest_g: dict[str, float]
    failure: str | None


def _try(mset: Sequence[Mounting3D], assembly: Assembly, angles: FloatArray, runs: int,
         noise: list[float], k0: list[float], g: float, targets: MountingTargets | None,
         need_negative: bool) -> _Outcome:
    span = identified_span(list(mset), angles)
    if span.rank < 3:
        unknown = "; ".join("(" + ", ".join(f"{c:.6g}" for c in d) + ")"
                            for d in span.unidentified)
        return _Outcome({}, {}, f"spans {span.rank} dimension(s): the sensitivity along "
                                f"{unknown} is not identified")
    u = plan_up_vectors((m, angles) for m in mset)
    f = g * np.tile(u, (runs, 1))
    crb: dict[str, Uncertainty3D] = {}
    lowest: dict[str, float] = {}
    for i, axis in enumerate(assembly.axes):
        s = axis.vector
        lowest[axis.name] = float(np.min(u @ s))
        try:
            _, crb[axis.name] = design_crb_3d(f, w=s / k0[i], c=0.0, noise_code_std=noise[i],
                                              k0_mps2_per_code=k0[i])
        except (IdentifiabilityError, DesignError) as exc:
            return _Outcome(crb, lowest, str(exc).removeprefix("axis design: "))
    if targets is not None:
        for axis in assembly.axes:
            missed = targets.missed(crb[axis.name])
            if missed:
                name, got, want = missed[0]
                return _Outcome(crb, lowest, f"axis {axis.name}: {_WORDS[name]} u {got:.3g} "
                                             f"{_UNITS[name]} > target {want:.3g} "
                                             f"{_UNITS[name]}")
    if need_negative:
        for axis in assembly.axes:
            if lowest[axis.name] > -K2_MIN_NEGATIVE_G:
                return _Outcome(crb, lowest, f"axis {axis.name}: s·f reaches only "
                                             f"{lowest[axis.name]:+.3f} g, not "
                                             f"−{K2_MIN_NEGATIVE_G:g} g (K2)")
    return _Outcome(crb, lowest, None)


def choose_mountings(
    assembly: Assembly,
    angles_deg: npt.ArrayLike,
    *,
    noise_code_std: float | Sequence[float],
    k0_mps2_per_code: float | Sequence[float],
    g_mps2: float,
    runs_per_mounting: int = 2,
    targets: MountingTargets | None = None,
    need_negative: bool = False,
    candidates: Sequence[Mounting3D | str] = DEFAULT_CANDIDATES,
) -> MountingPlan:
    """The fewest mountings of ``candidates`` for ``assembly`` swept over ``angles_deg`` in
    each (see the module's docstring for the order and the conditions). ``noise_code_std``
    (codes per position mean) and ``k0_mps2_per_code`` may be per axis.

    Raises InputError with one line naming the axis and the target (or the K2 reach, or the
    unidentified direction) that even every candidate together misses.
    """
    if not isinstance(assembly, Assembly):
        raise InputError(f"assembly: expected an Assembly, got {type(assembly).__name__}")
    angles = _angles(angles_deg)
    n = len(assembly.axes)
    noise = _per_axis("noise_code_std", noise_code_std, n)
    k0 = _per_axis("k0_mps2_per_code", k0_mps2_per_code, n)
    g = _per_axis("g_mps2", g_mps2, 1)[0]
    if isinstance(runs_per_mounting, bool) or not isinstance(runs_per_mounting, int) \
            or runs_per_mounting < 1:
        raise InputError(f"runs_per_mounting {runs_per_mounting!r}: expected an integer ≥ 1")
    if targets is not None and not isinstance(targets, MountingTargets):
        raise InputError("targets: expected MountingTargets (bias_mps2, scale_error_ppm, "
                         "direction_deg)")
    cands = _candidates(candidates)

    def order_of(mset: tuple[Mounting3D, ...]) -> tuple[str, ...]:
        return tuple(m.name for m in mset) * runs_per_mounting

    sets = [mset for size in range(1, len(cands) + 1)
            for mset in itertools.combinations(cands, size)]
    # fewest mountings, then fewest remounts, then candidate order (combinations keep it)
    sets.sort(key=lambda ms: (len(ms), remount_count(order_of(ms))))
    reasons: list[str] = []
    for index, mset in enumerate(sets):
        outcome = _try(mset, assembly, angles, runs_per_mounting, noise, k0, g, targets,
                       need_negative)
        if outcome.failure is not None:
            reasons.append(f"{_label(mset)}: {outcome.failure}")
            continue
        cost = (len(mset), remount_count(order_of(mset)))
        rivals = [(ms, _try(ms, assembly, angles, runs_per_mounting, noise, k0, g, targets,
                            need_negative))
                  for ms in sets[index + 1:]
                  if (len(ms), remount_count(order_of(ms))) == cost]
        passing = [(mset, outcome)] + [(ms, o) for ms, o in rivals if o.failure is None]
        # min() keeps the first of equals: the candidates' order breaks a tie
        chosen, best = min(passing, key=lambda t: _score(t[1].crb, [o.crb for _, o in passing]))
        reasons += _passed_over(sets, index, chosen, cands, assembly, angles, runs_per_mounting,
                                noise, k0, g, best)
        runs = order_of(chosen)
        return MountingPlan(
            mountings=tuple(m.name for m in chosen), orientations=tuple(chosen), runs=runs,
            remounts=remount_count(runs),
            runs_per_mounting=runs_per_mounting, crb=MappingProxyType(best.crb),
            lowest_g=MappingProxyType(best.lowest_g), targets=targets,
            need_negative=need_negative, reasons=tuple(reasons))
    # every set fails: the full set is the best there is (rows only add information, so its
    # bounds are the lowest of all), and its reason is the last
    raise InputError(f"no set of the candidate mountings will do ({runs_per_mounting} run(s) "
                     f"each); with all of them, {reasons[-1]}")


_BOUNDS = ("bias_mps2", "scale_error_ppm", "direction_deg")


def _top(crb: Mapping[str, Uncertainty3D], name: str) -> float:
    return max(float(getattr(u, name)) for u in crb.values())


def _score(crb: Mapping[str, Uncertainty3D],
           among: Sequence[Mapping[str, Uncertainty3D]]) -> float:
    """The geometric mean of a set's worst bounds, each over the smallest of ``among``."""
    return math.prod(_top(crb, n) / min(_top(c, n) for c in among) for n in _BOUNDS) ** (1 / 3)


def _worst(crb: Mapping[str, Uncertainty3D]) -> str:
    """The worst axis's bounds of a set, for a reason line."""
    def top(name: str) -> float:
        return max(float(getattr(u, name)) for u in crb.values())
    return (f"worst u bias {top('bias_mps2'):.3g} m/s², scale {top('scale_error_ppm'):.3g} ppm, "
            f"direction {top('direction_deg'):.3g} deg")


def _passed_over(sets: list[tuple[Mounting3D, ...]], index: int, chosen: tuple[Mounting3D, ...],
                 cands: list[Mounting3D], assembly: Assembly, angles: FloatArray, runs: int,
                 noise: list[float], k0: list[float], g: float, outcome: _Outcome) -> list[str]:
    """Why the other sets of the same size (from ``index`` on) and the chosen set plus one
    more candidate were not taken, with their bounds against the chosen set's."""
    mine = _worst(outcome.crb)
    out = []
    for mset in sets[index:]:
        if len(mset) != len(chosen) or mset == chosen:
            continue
        other = _try(mset, assembly, angles, runs, noise, k0, g, None, False)
        what = other.failure if other.failure is not None else _worst(other.crb)
        out.append(f"{_label(mset)}: as few mountings and remounts, larger bounds or later "
                   f"in the candidates' order ({what}; chosen: {mine})")
    extra = next((m for m in cands if m not in chosen), None)
    if extra is not None:
        larger = (*chosen, extra)
        other = _try(larger, assembly, angles, runs, noise, k0, g, None, False)
        order = tuple(m.name for m in larger) * runs
        out.append(f"{_label(larger)}: not needed ({len(chosen)} mounting(s) do); "
                   f"{remount_count(order)} remounts instead of "
                   f"{remount_count(tuple(m.name for m in chosen) * runs)} for "
                   f"{_worst(other.crb)} (chosen: {mine})")
    return out


def one_axis_at_a_time(assembly: Assembly, *, runs_per_axis: int = PAPER_RUNS_PER_AXIS,
                       candidates: Sequence[Mounting3D | str] = DEFAULT_CANDIDATES
                       ) -> OneAxisPlan:
    """The paper's procedure: each axis in turn, in the candidate mounting whose tilt plane
    holds it (smallest component along the tilt axis; ties: candidate order), swept
    ``runs_per_axis`` times. A plane mounting measures the axis's in-plane angle only: the
    procedure identifies no axis in 3-D; it is here to compare station time against."""
    if not isinstance(assembly, Assembly):
        raise InputError(f"assembly: expected an Assembly, got {type(assembly).__name__}")
    if isinstance(runs_per_axis, bool) or not isinstance(runs_per_axis, int) \
            or runs_per_axis < 1:
        raise InputError(f"runs_per_axis {runs_per_axis!r}: expected an integer ≥ 1")
    cands = _candidates(candidates)
    mountings: list[str] = []
    off: list[float] = []
    for axis in assembly.axes:
        # min over candidates of |s·e_tilt|; round so that equal geometry ties to the order
        scores = [round(abs(float(axis.vector @ m.e_tilt)), 12) for m in cands]
        best = int(np.argmin(scores))
        mountings.append(cands[best].name)
        off.append(scores[best])
    runs = tuple(m for m in mountings for _ in range(runs_per_axis))
    return OneAxisPlan(axes=assembly.names, mountings=tuple(mountings), out_of_plane=tuple(off),
                       runs=runs, remounts=remount_count(runs), runs_per_axis=runs_per_axis)
