"""Placing sensitivity axes: how the orientation of m ≥ 3 accelerometer axes turns per-axis errors
into the error of the estimated acceleration vector (the paper's second part).

Axis i measures aᵢ = uᵢ·a + δaᵢ with the unit direction (the paper's angles, α the azimuth of the
axis's projection onto the Oxz plane from Ox, θ the angle from Oy)

    u(α, θ) = (cos α·sin θ, cos θ, sin α·sin θ).

Stacking the uᵢ as rows of A (m×3), the estimate â = M·(A·a + δa) with an estimation matrix M,
so the vector error is dâ = M·δa:

- ``ols``: M = A⁺ = (AᵀA)⁻¹Aᵀ, the paper's ordinary least squares;
- ``wls``: M = (AᵀWA)⁻¹AᵀW with W = diag(1/σᵢ²) from the axes' standard deviations σᵢ. It is the
  minimum-variance linear estimator, so it never loses under ``rms`` and wins when the axes differ
  in accuracy.

Error criteria of a layout, all in m/s²:

- ``signed``: ‖M·δa‖ with δa's signs as given (the paper's criterion). It describes an
  *uncompensated, known* bias; a known bias is better subtracted than placed.
- ``rms``: errors independent, standard deviations σᵢ (default |δaᵢ|), sign unknown:
  √trace(M·diag(σ²)·Mᵀ), the RMS length of dâ.
- ``worst``: bounded errors |δaᵢ| of unknown sign: max over sᵢ = ±|δaᵢ| of ‖M·s‖ (exact, by
  enumerating the 2^(m−1) sign patterns that differ by more than a global sign).

Every evaluation also reports the 2-norm condition number of A. :func:`optimize` searches the 2m
angles (multi-start + scipy.optimize local refine, deterministic for a seed) or the "technologically
simple" cube family (axes along cube face normals, edges or diagonals; exhaustive for m ≤ 5), and
reports the loss of given layouts against the optimum in percent as the paper does.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal, cast

import numpy as np
import numpy.typing as npt

from harness.core.errors import InputError

FloatArray = npt.NDArray[np.float64]
Criterion = Literal["signed", "rms", "worst"]
Estimator = Literal["ols", "wls"]
Family = Literal["free", "cube"]
CRITERIA: tuple[Criterion, ...] = ("signed", "rms", "worst")
ESTIMATORS: tuple[Estimator, ...] = ("ols", "wls")
FAMILIES: tuple[Family, ...] = ("free", "cube")

#: ``worst`` enumerates 2^(m−1) sign patterns; beyond this many axes that stops being cheap.
MAX_AXES_WORST = 16
#: The cube family is searched exhaustively up to this many axes (3·26^(m−1) layouts).
MAX_AXES_CUBE_EXHAUSTIVE = 5
#: Relative smallest singular value of A below which a layout counts as rank < 3.
_RANK_RTOL = 1.0e-10
#: An optimum error below this fraction of the input errors' scale counts as exactly zero, so the
#: loss against it is unbounded rather than a meaningless 10¹⁰ %.
_ZERO_RTOL = 1.0e-9
#: The search treats layouts with cond(W^½·A) above this as singular (the criteria blow up there).
_SEARCH_MAX_COND = 1.0e6
#: Objective value for a (numerically) singular layout during the search, in units of the
#: normalised errors; far above any finite layout's error.
_SINGULAR_PENALTY = 1.0e6
#: An optimum worse conditioned than this is reported as near-degenerate (success = False).
DEGENERATE_CONDITION = 10.0
#: Batch size for the exhaustive cube search (keeps memory in the tens of MB).
_CUBE_CHUNK = 65536

#: The paper's numerically found optimum as (α, θ) in degrees, axes 1…4.
PAPER_OPTIMUM_DEG: tuple[tuple[float, float], ...] = ((66.0, 86.0), (-24.0, 86.0), (1.0, 6.0),
                                                       (-130.0, 86.0))
#: The paper's maximum biases of its three measured axes, m/s².
PAPER_ERRORS_MPS2: tuple[float, float, float] = (0.402, 0.142, 0.035)
#: The paper reports 0.3315 m/s² for OxOyOzOx, reproduced only with a fourth error equal to the
#: mean of the three measured ones (0.193 m/s²) under ``signed``; see docs/layout.md.
PAPER_FOUR_ERRORS_MPS2: tuple[float, float, float, float] = (
    *PAPER_ERRORS_MPS2, round(sum(PAPER_ERRORS_MPS2) / 3.0, 6))


# ---------------------------------------------------------------------------------------------
# Directions and layouts
# ---------------------------------------------------------------------------------------------


def axis_vector(alpha_deg: float, theta_deg: float) -> FloatArray:
    """Unit direction u(α, θ) = (cos α·sin θ, cos θ, sin α·sin θ) from the paper's angles (deg)."""
    a = math.radians(alpha_deg)
    t = math.radians(theta_deg)
    return np.array([math.cos(a) * math.sin(t), math.cos(t), math.sin(a) * math.sin(t)])


def axis_angles_deg(vector: npt.ArrayLike) -> tuple[float, float]:
    """(α, θ) in degrees of a direction: θ ∈ [0, 180] from Oy, α ∈ (−180, 180] from Ox in Oxz.

    α is set to 0 for an axis along ±Oy, where it is undefined.
    """
    u = np.asarray(vector, dtype=float)
    u = u / np.linalg.norm(u)
    theta = math.degrees(math.acos(min(1.0, max(-1.0, float(u[1])))))
    if math.hypot(float(u[0]), float(u[2])) < 1e-12:
        return 0.0, _clean(theta)
    alpha = math.degrees(math.atan2(float(u[2]), float(u[0])))
    if alpha <= -180.0 + 1e-12:
        alpha = 180.0
    return _clean(alpha), _clean(theta)


def _clean(x: float) -> float:
    """Round away floating-point dust (1e-15, −0.0) so printed angles read as typed."""
    r = round(x, 9)
    return 0.0 if r == 0.0 else r


@dataclass(frozen=True)
class Layout:
    """An ordered set of m sensitivity axes; axis i pairs with the i-th per-axis error.

    ``vectors`` holds unit directions (x, y, z) in the base frame Oxyz.
    """

    name: str
    vectors: tuple[tuple[float, float, float], ...]

    @classmethod
    def from_vectors(cls, vectors: Iterable[npt.ArrayLike], name: str = "custom") -> Layout:
        """Layout from directions; each is normalised (it gives a direction, not a gain)."""
        rows: list[tuple[float, float, float]] = []
        for i, v in enumerate(vectors, start=1):
            arr = np.asarray(v, dtype=float).ravel()
            if arr.size != 3:
                raise InputError(f"axis {i}: a direction needs 3 components, got {arr.size}")
            norm = float(np.linalg.norm(arr))
            if not np.all(np.isfinite(arr)) or norm == 0.0:
                raise InputError(f"axis {i}: direction {arr.tolist()} is not a finite nonzero "
                                 "vector")
            arr = arr / norm
            rows.append((float(arr[0]), float(arr[1]), float(arr[2])))
        return cls(name=name, vectors=tuple(rows))

    @classmethod
    def from_angles(cls, angles_deg: Iterable[Sequence[float]], name: str = "custom") -> Layout:
        """Layout from the paper's (α, θ) pairs in degrees."""
        rows = []
        for i, pair in enumerate(angles_deg, start=1):
            if len(pair) != 2:
                raise InputError(f"axis {i}: expected an (alpha, theta) pair, got {len(pair)} "
                                 "numbers")
            if not all(math.isfinite(float(p)) for p in pair):
                raise InputError(f"axis {i}: angles {list(pair)} are not finite")
            rows.append(axis_vector(float(pair[0]), float(pair[1])))
        return cls.from_vectors(rows, name=name)

    @property
    def m(self) -> int:
        """Number of axes."""
        return len(self.vectors)

    @property
    def matrix(self) -> FloatArray:
        """A (m×3): the unit directions as rows (a fresh array; the layout stays immutable)."""
        return np.array(self.vectors, dtype=float).reshape(-1, 3)

    @property
    def angles_deg(self) -> tuple[tuple[float, float], ...]:
        """The axes as (α, θ) in degrees (α ∈ (−180, 180], θ ∈ [0, 180])."""
        return tuple(axis_angles_deg(v) for v in self.vectors)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "axes_deg": [[a, t] for a, t in self.angles_deg],
            "unit_vectors": [[_clean(c) for c in v] for v in self.vectors],
        }


_BASE = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def orthogonal_layout(m: int = 4, redundant: str = "x") -> Layout:
    """The orthogonal triad Ox, Oy, Oz followed by m − 3 redundant axes cycling from ``redundant``.

    m = 4 with ``redundant="x"`` is the paper's "OxOyOzOx".
    """
    if m < 3:
        raise InputError(f"a layout needs at least 3 axes, got {m}")
    if redundant not in _BASE:
        raise InputError(f"redundant axis {redundant!r}: expected x, y or z")
    order = "xyz"
    start = order.index(redundant)
    names = ["x", "y", "z"] + [order[(start + k) % 3] for k in range(m - 3)]
    return Layout.from_vectors([_BASE[n] for n in names],
                               name="Ox" + "Oy" + "Oz" + "".join("O" + n for n in names[3:]))


def cone_layout(m: int, name: str | None = None) -> Layout:
    """m ≥ 3 axes on a cone about Oy at the "magic" half-angle arccos(1/√3) ≈ 54.74°, spaced
    360°/m in azimuth: AᵀA = (m/3)·I, so the condition number is 1 for every m (a tight frame)."""
    if m < 3:
        raise InputError(f"a layout needs at least 3 axes, got {m}")
    theta = math.degrees(math.acos(1.0 / math.sqrt(3.0)))
    return Layout.from_angles([(360.0 * k / m, theta) for k in range(m)],
                              name=name or f"cone{m}")


def _tetrahedron() -> Layout:
    s = 1.0 / math.sqrt(3.0)
    return Layout.from_vectors([(s, s, s), (s, -s, -s), (-s, s, -s), (-s, -s, s)],
                               name="tetrahedron")


def _triad_diagonal() -> Layout:
    # The "3 + 1 skewed" redundant IMU: an orthogonal triad plus one axis along the cube diagonal,
    # which sees every base axis equally and so backs up any one failed axis.
    s = 1.0 / math.sqrt(3.0)
    return Layout.from_vectors([(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (s, s, s)],
                               name="triad-diagonal")


def _dodecahedron() -> Layout:
    # Six axes normal to the faces of a regular dodecahedron (= icosahedron vertices up to sign),
    # the classic six-sensor redundant IMU; a tight frame with AᵀA = 2·I.
    p = (1.0 + math.sqrt(5.0)) / 2.0
    return Layout.from_vectors([(0.0, 1.0, p), (0.0, -1.0, p), (1.0, p, 0.0), (-1.0, p, 0.0),
                                (p, 0.0, 1.0), (p, 0.0, -1.0)], name="dodecahedron")


_NAMED: Mapping[str, Callable[[], Layout]] = MappingProxyType({
    "OxOyOz": lambda: orthogonal_layout(3),
    "OxOyOzOx": lambda: orthogonal_layout(4, "x"),
    "OxOyOzOy": lambda: orthogonal_layout(4, "y"),
    "OxOyOzOz": lambda: orthogonal_layout(4, "z"),
    "triad-diagonal": _triad_diagonal,
    "tetrahedron": _tetrahedron,
    "cone4": lambda: cone_layout(4),
    "cone5": lambda: cone_layout(5),
    "cone6": lambda: cone_layout(6),
    "dodecahedron": _dodecahedron,
    "paper": lambda: Layout.from_angles(PAPER_OPTIMUM_DEG, name="paper"),
})
#: Names accepted by :func:`named_layout` (matched case-insensitively).
NAMED_LAYOUTS: tuple[str, ...] = tuple(_NAMED)


def named_layout(name: str) -> Layout:
    """A named layout: ``OxOyOz``, ``OxOyOzOx``/``Oy``/``Oz`` (orthogonal triad + one redundant
    axis), ``triad-diagonal`` (triad + cube diagonal), ``tetrahedron``, ``cone4``/``5``/``6``,
    ``dodecahedron`` (6 axes) and ``paper`` (the paper's optimum, (66°, 86°), (−24°, 86°),
    (1°, 6°), (−130°, 86°))."""
    for key, build in _NAMED.items():
        if key.lower() == name.strip().lower():
            return build()
    raise InputError(f"unknown named layout {name!r}; known: {', '.join(NAMED_LAYOUTS)}")


# ---------------------------------------------------------------------------------------------
# Per-axis errors
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisErrors:
    """Per-axis errors in m/s²: ``errors_mps2`` (signed δaᵢ, for ``signed`` and, as bounds
    |δaᵢ|, for ``worst``) and ``std_mps2`` (standard deviations σᵢ for ``rms`` and the WLS
    weights; |δaᵢ| unless given, e.g. a passport's bias uncertainty)."""

    errors_mps2: tuple[float, ...]
    std_mps2: tuple[float, ...]
    labels: tuple[str, ...]
    source: str = "typed"

    @property
    def m(self) -> int:
        return len(self.errors_mps2)

    @property
    def scale_mps2(self) -> float:
        """The largest |δaᵢ| or σᵢ: every criterion is proportional to it."""
        return max([abs(e) for e in self.errors_mps2] + list(self.std_mps2) + [0.0])

    def to_dict(self) -> dict[str, Any]:
        return {"labels": list(self.labels), "errors_mps2": list(self.errors_mps2),
                "std_mps2": list(self.std_mps2), "source": self.source}


def axis_errors(errors_mps2: Iterable[float], std_mps2: Iterable[float] | None = None,
                labels: Iterable[str] | None = None, source: str = "typed") -> AxisErrors:
    """Validated per-axis errors (m/s²); ``std_mps2`` defaults to |errors|."""
    errs = tuple(_finite(e, f"error of axis {i}") for i, e in enumerate(errors_mps2, start=1))
    if len(errs) < 3:
        raise InputError(f"need errors for at least 3 axes, got {len(errs)}")
    if std_mps2 is None:
        stds = tuple(abs(e) for e in errs)
    else:
        stds = tuple(_finite(s, f"standard deviation of axis {i}")
                     for i, s in enumerate(std_mps2, start=1))
        if len(stds) != len(errs):
            raise InputError(f"{len(errs)} errors but {len(stds)} standard deviations")
        if any(s < 0.0 for s in stds):
            raise InputError("standard deviations must be ≥ 0")
    labs = tuple(labels) if labels is not None else tuple(str(i) for i in range(1, len(errs) + 1))
    if len(labs) != len(errs):
        raise InputError(f"{len(errs)} errors but {len(labs)} labels")
    return AxisErrors(errors_mps2=errs, std_mps2=stds, labels=labs, source=source)


def _finite(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InputError(f"{what}: {value!r} is not a number")
    x = float(value)
    if not math.isfinite(x):
        raise InputError(f"{what}: {value!r} is not finite")
    return x


def load_passport_errors(paths: Sequence[str | Path]) -> AxisErrors:
    """Per-axis errors from unit passports: for every axis of every file, in file order and the
    file's axis order, the pooled bias ``axes.<name>.pooled.bias_mps2`` (m/s²) as the error and
    its standard uncertainty ``bias_mps2_u`` as σ. Labels read ``<unit>:<axis>``."""
    if not paths:
        raise InputError("no passport files given")
    errors: list[float] = []
    stds: list[float] = []
    labels: list[str] = []
    for path in map(Path, paths):
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise InputError(f"cannot read passport {path}: {exc.strerror or exc}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"passport {path} is not valid JSON: {exc}") from None
        axes = data.get("axes") if isinstance(data, dict) else None
        if not isinstance(axes, dict) or not axes:
            raise InputError(f"passport {path}: no 'axes' object")
        unit = data.get("unit")
        unit_name = unit if isinstance(unit, str) and unit else path.stem.split(".")[0]
        for axis_name, axis in axes.items():
            where = f"passport {path}: axes.{axis_name}.pooled"
            pooled = axis.get("pooled") if isinstance(axis, dict) else None
            if not isinstance(pooled, dict):
                raise InputError(f"{where} is missing")
            for key in ("bias_mps2", "bias_mps2_u"):
                if key not in pooled:
                    raise InputError(f"{where}.{key} is missing")
            errors.append(_finite(pooled["bias_mps2"], f"{where}.bias_mps2"))
            u = _finite(pooled["bias_mps2_u"], f"{where}.bias_mps2_u")
            if u < 0.0:
                raise InputError(f"{where}.bias_mps2_u is negative")
            stds.append(u)
            labels.append(f"{unit_name}:{axis_name}")
    return axis_errors(errors, stds, labels, source="passport")


# ---------------------------------------------------------------------------------------------
# Estimation matrices and criteria (array core, shared by evaluation and search)
# ---------------------------------------------------------------------------------------------


def _check_layout(a: FloatArray) -> None:
    if a.shape[0] < 3:
        raise InputError(f"a layout needs at least 3 axes, got {a.shape[0]}")
    s = np.linalg.svd(a, compute_uv=False)
    if s[-1] <= _RANK_RTOL * s[0]:
        raise InputError("the layout has rank < 3: its axes do not span space, so the "
                         "acceleration vector cannot be estimated")


def condition_number(layout: Layout | npt.ArrayLike) -> float:
    """2-norm condition number σ_max/σ_min of A (1 for a tight frame, √2 for OxOyOzOx)."""
    a = layout.matrix if isinstance(layout, Layout) else np.asarray(layout, dtype=float)
    s = np.linalg.svd(a, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0.0 else math.inf


def estimation_matrix(layout: Layout | npt.ArrayLike, estimator: Estimator = "ols",
                      std_mps2: Sequence[float] | None = None) -> FloatArray:
    """M (3×m) with â = M·measurements: ``ols`` A⁺ = (AᵀA)⁻¹Aᵀ; ``wls`` (AᵀWA)⁻¹AᵀW with
    W = diag(1/σᵢ²) (σ in m/s², all > 0). Raises InputError for a layout of rank < 3."""
    a = layout.matrix if isinstance(layout, Layout) else np.asarray(layout, dtype=float)
    _check_layout(a)
    if estimator == "ols":
        return np.linalg.pinv(a)
    if estimator != "wls":
        raise InputError(f"estimator {estimator!r}: expected one of {', '.join(ESTIMATORS)}")
    if std_mps2 is None or len(std_mps2) != a.shape[0]:
        raise InputError("wls needs one standard deviation per axis")
    sig = np.asarray(std_mps2, dtype=float)
    if np.any(sig <= 0.0):
        raise InputError("wls needs every standard deviation > 0 (an exact axis has infinite "
                         "weight)")
    w = 1.0 / sig**2
    return cast(FloatArray, np.linalg.solve(a.T @ (w[:, None] * a), a.T * w))


def sign_patterns(m: int) -> FloatArray:
    """The 2^(m−1) sign vectors (m × 2^(m−1)) with s₁ = +1; −s gives the same error length."""
    if m > MAX_AXES_WORST:
        raise InputError(f"at most {MAX_AXES_WORST} axes, got {m}: every evaluation reports "
                         "the worst criterion, which enumerates 2^(m−1) sign patterns")
    rows = [(1.0, *p) for p in itertools.product((1.0, -1.0), repeat=m - 1)]
    return np.array(rows, dtype=float).T


def _criteria_of(mat: FloatArray, d: FloatArray, sig: FloatArray,
                 patterns: FloatArray | None) -> tuple[float, float, float]:
    """(signed, rms, worst) for one estimation matrix; worst is NaN without patterns."""
    signed = float(np.linalg.norm(mat @ d))
    rms = float(np.linalg.norm(mat * sig))
    worst = (float(np.max(np.linalg.norm(mat @ (np.abs(d)[:, None] * patterns), axis=0)))
             if patterns is not None else math.nan)
    return signed, rms, worst


def loss_percent(given_mps2: float, optimum_mps2: float, *, scale_mps2: float = 0.0
                 ) -> float | None:
    """(given/optimum − 1)·100, the paper's "loss": 142 % means 2.42 × the optimum's error.

    None when the optimum is zero (≤ 1e-9·``scale_mps2``) and the given error is not: the loss
    is unbounded. Negative when the "given" layout is the better one.
    """
    tol = _ZERO_RTOL * scale_mps2
    if optimum_mps2 <= tol:
        return 0.0 if given_mps2 <= tol else None
    # Rounded to 1e-9 % so that equal layouts read 0.0, not −1e-14.
    return _clean((given_mps2 / optimum_mps2 - 1.0) * 100.0)


# ---------------------------------------------------------------------------------------------
# Evaluation
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LayoutEvaluation:
    """Errors of one layout for given per-axis errors, in m/s².

    ``error_mps2`` is the chosen ``criterion`` under the chosen ``estimator``;
    ``errors_by_criterion`` has all three under that estimator, ``ols_errors_by_criterion`` and
    ``wls_errors_by_criterion`` under each (WLS is None when some σᵢ = 0), and
    ``wls_gain_percent`` = (OLS − WLS)/OLS·100 per criterion — guaranteed ≥ 0 only for ``rms``.
    ``estimate_error_mps2`` is the vector dâ = M·δa (signed errors) in the base frame.
    """

    layout: Layout
    errors: AxisErrors
    criterion: Criterion
    estimator: Estimator
    error_mps2: float
    errors_by_criterion: Mapping[str, float]
    condition_number: float
    estimate_error_mps2: tuple[float, float, float]
    ols_errors_by_criterion: Mapping[str, float]
    wls_errors_by_criterion: Mapping[str, float] | None
    wls_gain_percent: Mapping[str, float | None] | None

    def to_dict(self) -> dict[str, Any]:
        layout = self.layout.to_dict()
        return {
            "layout": self.layout.name,
            "criterion": self.criterion,
            "estimator": self.estimator,
            "error_mps2": self.error_mps2,
            "errors_by_criterion": dict(self.errors_by_criterion),
            "condition_number": self.condition_number,
            "axes_deg": layout["axes_deg"],
            "unit_vectors": layout["unit_vectors"],
            "estimate_error_mps2": list(self.estimate_error_mps2),
            "axis_errors": self.errors.to_dict(),
            "ols_errors_by_criterion": dict(self.ols_errors_by_criterion),
            "wls_errors_by_criterion": (None if self.wls_errors_by_criterion is None
                                        else dict(self.wls_errors_by_criterion)),
            "wls_gain_percent": (None if self.wls_gain_percent is None
                                 else dict(self.wls_gain_percent)),
        }


def _coerce_errors(errors: AxisErrors | Sequence[float]) -> AxisErrors:
    return errors if isinstance(errors, AxisErrors) else axis_errors(errors)


def _check_criterion(criterion: str) -> Criterion:
    if criterion not in CRITERIA:
        raise InputError(f"criterion {criterion!r}: expected one of {', '.join(CRITERIA)}")
    return criterion


def _check_estimator(estimator: str) -> Estimator:
    if estimator not in ESTIMATORS:
        raise InputError(f"estimator {estimator!r}: expected one of {', '.join(ESTIMATORS)}")
    return estimator


def evaluate(layout: Layout, errors: AxisErrors | Sequence[float], criterion: str = "signed",
             estimator: str = "ols") -> LayoutEvaluation:
    """Evaluate ``layout`` for per-axis ``errors`` (m/s²; a plain sequence means σ = |δa|).

    Raises InputError when the counts differ, m < 3, or the layout has rank < 3.
    """
    crit = _check_criterion(criterion)
    est = _check_estimator(estimator)
    errs = _coerce_errors(errors)
    if errs.m != layout.m:
        raise InputError(f"{errs.m} errors for {layout.m} axes: give one error per axis")
    a = layout.matrix
    _check_layout(a)
    d = np.array(errs.errors_mps2)
    sig = np.array(errs.std_mps2)
    patterns = sign_patterns(layout.m)
    m_ols = estimation_matrix(a, "ols")
    ols: dict[str, float] = dict(zip(CRITERIA, _criteria_of(m_ols, d, sig, patterns),
                                     strict=True))
    wls: dict[str, float] | None = None
    gain: dict[str, float | None] | None = None
    m_wls: FloatArray | None = None
    if np.all(sig > 0.0):
        m_wls = estimation_matrix(a, "wls", errs.std_mps2)
        wls = dict(zip(CRITERIA, _criteria_of(m_wls, d, sig, patterns), strict=True))
        gain = {}
        for c in CRITERIA:
            # (OLS − WLS)/OLS·100: the share of the OLS error that weighting removes.
            gain[c] = None if ols[c] <= _ZERO_RTOL * errs.scale_mps2 else _clean(
                (ols[c] - wls[c]) / ols[c] * 100.0)
    if est == "wls" and (wls is None or m_wls is None):
        raise InputError("wls needs every standard deviation > 0 (an exact axis has infinite "
                         "weight)")
    chosen = ols if est == "ols" else cast(dict[str, float], wls)
    mat = m_ols if est == "ols" else cast(FloatArray, m_wls)
    vec = mat @ d
    return LayoutEvaluation(
        layout=layout, errors=errs, criterion=crit, estimator=est,
        error_mps2=chosen[crit], errors_by_criterion=MappingProxyType(dict(chosen)),
        condition_number=condition_number(a),
        estimate_error_mps2=(float(vec[0]), float(vec[1]), float(vec[2])),
        ols_errors_by_criterion=MappingProxyType(ols),
        wls_errors_by_criterion=None if wls is None else MappingProxyType(wls),
        wls_gain_percent=None if gain is None else MappingProxyType(gain),
    )


@dataclass(frozen=True)
class Comparison:
    """A layout's evaluation and its loss in percent against a reference (an optimum, or another
    layout): ``loss_percent`` for the chosen criterion, ``loss_percent_by_criterion`` for all
    three (None = unbounded: the reference's error is zero)."""

    evaluation: LayoutEvaluation
    reference: LayoutEvaluation
    loss_percent: float | None
    loss_percent_by_criterion: Mapping[str, float | None]

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.evaluation.layout.name,
            "reference": self.reference.layout.name,
            "error_mps2": self.evaluation.error_mps2,
            "errors_by_criterion": dict(self.evaluation.errors_by_criterion),
            "condition_number": self.evaluation.condition_number,
            "axes_deg": [list(p) for p in self.evaluation.layout.angles_deg],
            "loss_percent": self.loss_percent,
            "loss_percent_by_criterion": dict(self.loss_percent_by_criterion),
        }


def compare(evaluation: LayoutEvaluation, reference: LayoutEvaluation) -> Comparison:
    """Loss of ``evaluation`` against ``reference`` (same errors, criterion and estimator)."""
    scale = evaluation.errors.scale_mps2
    by: dict[str, float | None] = {
        c: loss_percent(evaluation.errors_by_criterion[c], reference.errors_by_criterion[c],
                        scale_mps2=scale)
        for c in CRITERIA}
    return Comparison(evaluation=evaluation, reference=reference,
                      loss_percent=by[evaluation.criterion],
                      loss_percent_by_criterion=MappingProxyType(by))


# ---------------------------------------------------------------------------------------------
# The paper's figure from measured axes
# ---------------------------------------------------------------------------------------------

#: The criterion of :func:`evaluate` (and ``harness layout evaluate``) when none is given.
DEFAULT_CRITERION: Criterion = "signed"


def measured_axis_error_mps2(bias_u_mps2: float, scale_error_u_ppm: float,
                             direction_u_deg: float, g_mps2: float) -> float:
    """The error (m/s²) an axis compensated with its measured parameters still has at 1 g:
    √(u_b² + (g·u_k/k)² + (g·u_θ)²) with the bias u in m/s², the scale-error u in ppm of k0 and
    the direction u (RMS angle) in degrees, turned into radians.

    Why this sum: compensation removes the measured bias, scale and direction, so what is left
    of each is its estimation error. The bias error adds u_b whatever the orientation; a
    scale error δk/k makes a reading of a (up to g at rest) wrong by a·δk/k, g·u_k/k at 1 g;
    a direction error δθ (the RMS angle, both tilts in quadrature) makes s·f wrong by up to
    g·δθ, the projection of the force onto the tilt. The three come from independent terms of
    the fit's covariance to first order and enter in quadrature — a standard uncertainty at
    full scale (1 g), the per-axis "error" the paper's vector criterion takes.
    """
    values = {"bias_u_mps2": bias_u_mps2, "scale_error_u_ppm": scale_error_u_ppm,
              "direction_u_deg": direction_u_deg}
    for name, v in values.items():
        x = _finite(v, name)
        if x < 0.0:
            raise InputError(f"{name}: expected an uncertainty ≥ 0, got {v!r}")
    g = _finite(g_mps2, "g_mps2")
    if not g > 0.0:
        raise InputError(f"g_mps2: expected a positive local gravity in m/s², got {g_mps2!r}")
    return math.sqrt(float(bias_u_mps2) ** 2 + (g * float(scale_error_u_ppm) * 1e-6) ** 2
                     + (g * math.radians(float(direction_u_deg))) ** 2)


def assembly_vector_error(directions: npt.ArrayLike, axis_error_mps2: npt.ArrayLike,
                          criterion: str = DEFAULT_CRITERION) -> float:
    """The vector error (m/s²) of axes along ``directions`` (n×3, any lengths: each is
    normalised) with per-axis errors ``axis_error_mps2`` (n, m/s²) under ``criterion`` with
    the paper's OLS estimate: the number ``harness layout evaluate --vectors … --errors …``
    reports for them (:func:`evaluate`'s ``error_mps2``)."""
    try:
        d = np.asarray(directions, dtype=np.float64)
        e = np.asarray(axis_error_mps2, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("directions and axis errors: expected numbers") from None
    if d.ndim != 2 or d.shape[1] != 3:
        raise InputError(f"directions: expected shape (n, 3), got {d.shape}")
    if e.shape != (d.shape[0],):
        raise InputError(f"axis_error_mps2: expected {d.shape[0]} errors (one per direction), "
                         f"got shape {e.shape}")
    layout = Layout.from_vectors(d, name="measured")
    return evaluate(layout, [float(x) for x in e], criterion, "ols").error_mps2


# ---------------------------------------------------------------------------------------------
# Optimisation
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OptimizeResult:
    """The best layout found, scipy.optimize-style.

    ``x`` holds the optimum's (α₁, θ₁, α₂, θ₂, …) in degrees and ``fun`` its error (m/s²) under
    ``criterion``/``estimator``; ``evaluation`` has every criterion. ``comparisons`` gives the
    loss of reference layouts against the optimum; ``loss_percent`` is the one of ``baseline``
    (the orthogonal triad with redundant axes from Ox — "OxOyOzOx" for m = 4). ``exhaustive``
    says the whole family was searched (cube family, m ≤ 5); ``nstarts`` counts local searches
    (or, exhaustive, layouts scored) and ``nfev`` criterion evaluations in local searches.
    ``success`` is False, with a warning, when no ``max_condition`` was set and the best layout
    is near-degenerate (cond(A) > 10): typically the criterion keeps falling as the layout
    degenerates (``signed`` does that whenever the known biases can nearly cancel), so there is
    no proper minimum and the layout is just where the search stopped — set ``max_condition``.
    """

    x: tuple[float, ...]
    fun: float
    layout: Layout
    evaluation: LayoutEvaluation
    criterion: Criterion
    estimator: Estimator
    family: Family
    seed: int
    max_condition: float | None
    success: bool
    message: str
    nstarts: int
    nfev: int
    exhaustive: bool
    baseline: str
    loss_percent: float | None
    comparisons: tuple[Comparison, ...] = field(default=())
    warnings: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.evaluation.to_dict(),
            "warnings": list(self.warnings),
            "family": self.family,
            "seed": self.seed,
            "max_condition": self.max_condition,
            "success": self.success,
            "message": self.message,
            "nstarts": self.nstarts,
            "nfev": self.nfev,
            "exhaustive": self.exhaustive,
            "baseline": self.baseline,
            "loss_percent": self.loss_percent,
            "comparisons": [c.to_dict() for c in self.comparisons],
        }


def _angles_matrix(x: FloatArray) -> FloatArray:
    """A (m×3) from x = (α₁, θ₁, α₂, θ₂, …) in radians."""
    al = x[0::2]
    th = x[1::2]
    st = np.sin(th)
    return np.column_stack((np.cos(al) * st, np.cos(th), np.sin(al) * st))


def _chain_angles(x: FloatArray, grad_a: FloatArray) -> FloatArray:
    """d/dx from d/dA (m×3, or K×m×3 for K functions) through u(α, θ)."""
    al = x[0::2]
    th = x[1::2]
    sa, ca, st, ct = np.sin(al), np.cos(al), np.sin(th), np.cos(th)
    du_da = np.column_stack((-sa * st, np.zeros_like(al), ca * st))
    du_dt = np.column_stack((ca * ct, -st, sa * ct))
    out = np.empty((*grad_a.shape[:-2], x.size))
    out[..., 0::2] = np.sum(grad_a * du_da, axis=-1)
    out[..., 1::2] = np.sum(grad_a * du_dt, axis=-1)
    return out


def _vectors_x(a: FloatArray) -> FloatArray:
    """x (radians) of a direction matrix, the inverse of :func:`_angles_matrix`."""
    out = np.empty(2 * a.shape[0])
    for i, u in enumerate(a):
        al, th = axis_angles_deg(u)
        out[2 * i] = math.radians(al)
        out[2 * i + 1] = math.radians(th)
    return out


@dataclass(frozen=True)
class _Problem:
    """The normalised search problem.

    Errors are divided by their scale so criteria are O(1), which keeps optimiser tolerances
    meaningful whatever the magnitude. WLS is folded in by row scaling: with Ã = W^½·A,
    d̃ = W^½·d and σ̃ = W^½·σ the estimator is the OLS one of Ã, so one set of formulas (and
    analytic gradients) serves both estimators.
    """

    d: FloatArray
    sig: FloatArray
    root_w: FloatArray
    patterns: FloatArray | None
    criterion: Criterion
    max_condition: float | None

    def _solve(self, a: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """(Ã, G⁻¹) or None when Ã is beyond the search's condition cap."""
        at = self.root_w[:, None] * a
        g = at.T @ at
        lam = np.linalg.eigvalsh(g)
        if lam[0] <= lam[-1] / _SEARCH_MAX_COND**2:
            return None
        return at, cast(FloatArray, np.linalg.inv(g))

    def bounded(self) -> FloatArray:
        """The worst-case sign patterns scaled by |δaᵢ| and W^½ (m × 2^(m−1))."""
        assert self.patterns is not None
        return (self.root_w * np.abs(self.d))[:, None] * self.patterns

    def sq_terms(self, a: FloatArray) -> FloatArray | None:
        """Squared criterion (signed, rms) or the squared error per sign pattern (worst)."""
        sol = self._solve(a)
        if sol is None:
            return None
        at, gi = sol
        if self.criterion == "signed":
            e = gi @ (at.T @ (self.root_w * self.d))
            return np.array([e @ e])
        if self.criterion == "rms":
            mat = gi @ at.T
            return np.array([float(np.sum((mat * (self.root_w * self.sig)) ** 2))])
        e_k = gi @ (at.T @ self.bounded())
        return cast(FloatArray, np.sum(e_k**2, axis=0))

    def value(self, a: FloatArray) -> float:
        """The criterion (normalised units) of A, or the singular penalty."""
        terms = self.sq_terms(a)
        return _SINGULAR_PENALTY if terms is None else math.sqrt(float(np.max(terms)))

    def sq_terms_grad(self, x: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """Squared terms and their gradients (K × 2m) with respect to the angles x."""
        a = _angles_matrix(x)
        sol = self._solve(a)
        if sol is None:
            return None
        at, gi = sol
        if self.criterion == "rms":
            # F = tr(G⁻¹ÃᵀΣ̃ÃG⁻¹): dF/dÃ = 2Σ̃ÃG⁻² − 2Ã(KG⁻¹ + G⁻¹K), K = G⁻¹ÃᵀΣ̃ÃG⁻¹.
            s2 = (self.root_w * self.sig) ** 2
            b = at.T @ (s2[:, None] * at)
            k = gi @ b @ gi
            f = float(np.trace(k))
            grad_t = 2.0 * (s2[:, None] * at) @ (gi @ gi) - 2.0 * at @ (k @ gi + gi @ k)
            grads = grad_t[None, :, :]
            vals = np.array([f])
        else:
            # F = ‖e‖², e = G⁻¹Ãᵀd̃: dF/dÃ = 2[(d̃ − Ãe)hᵀ − Ãh·eᵀ], h = G⁻¹e (one per column).
            dt = ((self.root_w * self.d)[:, None] if self.criterion == "signed"
                  else self.bounded())
            e = gi @ (at.T @ dt)
            h = gi @ e
            r = dt - at @ e
            ah = at @ h
            grads = 2.0 * (np.einsum("ik,jk->kij", r, h) - np.einsum("ik,jk->kij", ah, e))
            vals = np.sum(e**2, axis=0)
        grad_a = self.root_w[None, :, None] * grads
        return vals, _chain_angles(x, grad_a)

    def cond(self, a: FloatArray) -> float:
        return condition_number(a)

    def feasible(self, a: FloatArray) -> bool:
        return self.max_condition is None or self.cond(a) <= self.max_condition * (1.0 + 1e-9)


def _local(problem: _Problem, x0: FloatArray) -> tuple[FloatArray, int]:
    """One local refinement from x0 (radians); returns the end point and evaluations used.

    Smooth criteria without a condition limit go to BFGS on the squared error (smooth even at
    a zero optimum). ``worst`` is a maximum of smooth terms, so it is solved in epigraph form
    (min τ s.t. τ ≥ ‖M·sₖ‖² for every pattern) by SLSQP, which also takes the condition limit as
    the smooth inequality C²·λ_min(AᵀA) − λ_max(AᵀA) ≥ 0. Gradients are analytic.
    """
    # here, not at the top: scipy.optimize costs a third of a second that `harness --help` and
    # `layout evaluate` need not pay
    from scipy.optimize import minimize

    n = x0.size
    count = [0]

    def fg(x: FloatArray) -> tuple[float, FloatArray]:
        count[0] += 1
        out = problem.sq_terms_grad(x)
        if out is None:
            return _SINGULAR_PENALTY**2, np.zeros(n)
        return float(out[0][0]), out[1][0]

    cons: list[dict[str, Any]] = []
    if problem.max_condition is not None:
        c2 = problem.max_condition**2

        def cond_con(z: FloatArray) -> float:
            lam = np.linalg.eigvalsh(_angles_matrix(z[:n]).T @ _angles_matrix(z[:n]))
            return float(c2 * lam[0] - lam[-1])

        def cond_jac(z: FloatArray) -> FloatArray:
            # dλ/dA = 2(Av)vᵀ for a unit eigenvector v of AᵀA.
            x = z[:n]
            a = _angles_matrix(x)
            _, vec = np.linalg.eigh(a.T @ a)
            v0, v2 = vec[:, 0], vec[:, -1]
            grad_a = 2.0 * c2 * np.outer(a @ v0, v0) - 2.0 * np.outer(a @ v2, v2)
            return np.append(_chain_angles(x, grad_a), 0.0)[: z.size]

        cons.append({"type": "ineq", "fun": cond_con, "jac": cond_jac})

    if problem.criterion != "worst" and not cons:
        # BFGS rather than L-BFGS-B: for 2m ≈ 8 variables L-BFGS-B's BLAS calls cost more than
        # the criterion itself (and much more when OpenBLAS threads compete for the cores).
        res = minimize(fg, x0, jac=True, method="BFGS", options={"maxiter": 300, "gtol": 1e-10})
        return np.asarray(res.x, dtype=float), count[0]

    if problem.criterion == "worst":
        k = problem.bounded().shape[1]

        def terms(z: FloatArray) -> FloatArray:
            count[0] += 1
            out = problem.sq_terms_grad(z[:n])
            if out is None:
                return np.full(k, -_SINGULAR_PENALTY)
            return cast(FloatArray, z[n] - out[0])

        def terms_jac(z: FloatArray) -> FloatArray:
            out = problem.sq_terms_grad(z[:n])
            if out is None:
                return np.zeros((k, n + 1))
            return np.column_stack((-out[1], np.ones(k)))

        cons.append({"type": "ineq", "fun": terms, "jac": terms_jac})
        z0 = np.append(x0, problem.value(_angles_matrix(x0)) ** 2)
        res = minimize(lambda z: float(z[n]), z0, jac=lambda z: np.eye(n + 1)[n],
                       method="SLSQP", constraints=cons, options={"maxiter": 300, "ftol": 1e-14})
        return np.asarray(res.x[:n], dtype=float), count[0]

    res = minimize(fg, x0, jac=True, method="SLSQP", constraints=cons,
                   options={"maxiter": 300, "ftol": 1e-14})
    return np.asarray(res.x, dtype=float), count[0]


def _reference_layouts(m: int) -> list[Layout]:
    """Known good layouts for m axes: starting points of the search and its guarantee — the
    optimum is never worse than any of them that meets the condition limit."""
    refs = [orthogonal_layout(m, r) for r in "xyz"] if m > 3 else [orthogonal_layout(3)]
    if m == 4:
        refs += [named_layout("paper"), named_layout("tetrahedron"),
                 named_layout("triad-diagonal")]
    if m == 6:
        refs.append(named_layout("dodecahedron"))
    refs.append(cone_layout(m))
    return refs


def _cube_directions() -> FloatArray:
    """The 26 cube directions with sign: 6 face normals, 12 edges, 8 diagonals (unit rows)."""
    dirs = [v for v in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(v)]
    arr = np.array(dirs, dtype=float)
    return cast(FloatArray, arr / np.linalg.norm(arr, axis=1)[:, None])


def _batch_values(problem: _Problem, a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Criterion values and condition numbers for a batch of layouts a (N×m×3); singular → inf."""
    aw = problem.root_w[None, :, None] * a
    awt = np.swapaxes(aw, 1, 2)
    g = awt @ aw
    lam = np.linalg.eigvalsh(g)
    ok = lam[:, 0] > lam[:, -1] / _SEARCH_MAX_COND**2
    g_ok = np.where(ok[:, None, None], g, np.eye(3))
    mat = np.linalg.solve(g_ok, awt)
    if problem.criterion == "signed":
        val = np.linalg.norm(mat @ (problem.root_w * problem.d), axis=1)
    elif problem.criterion == "rms":
        val = np.sqrt(np.sum((mat * (problem.root_w * problem.sig)) ** 2, axis=(1, 2)))
    else:
        val = np.max(np.linalg.norm(mat @ problem.bounded(), axis=1), axis=1)
    # Condition number of A itself (not of the weighted system), as reported everywhere.
    lam_a = np.linalg.eigvalsh(np.swapaxes(a, 1, 2) @ a)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.sqrt(lam_a[:, -1] / np.maximum(lam_a[:, 0], 0.0))
    val = np.where(ok, val, np.inf)
    cond = np.where(ok, cond, np.inf)
    return val, cond


def _cube_search(problem: _Problem, m: int, seed: int, starts: int
                 ) -> tuple[FloatArray, bool, int]:
    """Best cube-family layout: exhaustive for m ≤ 5, else seeded multi-start coordinate descent.

    Every criterion is invariant under a common orthogonal transform, and the cube's 48
    symmetries map the 26 directions onto themselves and act transitively on faces, edges and
    diagonals, so the first axis can be fixed to one representative of each class without losing
    an optimum (26× fewer layouts).
    """
    dirs = _cube_directions()
    limit = problem.max_condition

    def pick(vals: FloatArray, conds: FloatArray) -> int:
        feasible = vals if limit is None else np.where(conds <= limit * (1 + 1e-9), vals, np.inf)
        best = float(np.min(feasible))
        if not math.isfinite(best):
            return -1
        # Ties are common (symmetric layouts): prefer the best-conditioned, then the first, with
        # tolerances so rounding noise does not decide.
        tie = np.flatnonzero(feasible <= best * (1 + 1e-9) + 1e-15)
        good = tie[conds[tie] <= float(np.min(conds[tie])) * (1 + 1e-9)]
        return int(good[0])

    def better(v: float, c: float, best_v: float, best_c: float) -> bool:
        return v < best_v * (1 - 1e-9) or (v <= best_v * (1 + 1e-9) and c < best_c * (1 - 1e-9))

    # The orthogonal triads with redundant axes are cube layouts: start from the best of them,
    # so a tie keeps the familiar layout rather than a rotated copy of it.
    refs = np.stack([r.matrix for r in _reference_layouts(m)[: 3 if m > 3 else 1]])
    ref_vals, ref_conds = _batch_values(problem, refs)
    k0 = pick(ref_vals, ref_conds)
    best_val, best_cond = ((float(ref_vals[k0]), float(ref_conds[k0])) if k0 >= 0
                           else (math.inf, math.inf))
    best_a: FloatArray | None = refs[k0].copy() if k0 >= 0 else None

    if m <= MAX_AXES_CUBE_EXHAUSTIVE:
        reps = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
        reps /= np.linalg.norm(reps, axis=1)[:, None]
        rest = np.array(list(itertools.product(range(len(dirs)), repeat=m - 1)), dtype=np.intp)
        for r in reps:
            for lo in range(0, len(rest), _CUBE_CHUNK):
                idx = rest[lo:lo + _CUBE_CHUNK]
                a = np.concatenate((np.broadcast_to(r, (len(idx), 1, 3)), dirs[idx]), axis=1)
                vals, conds = _batch_values(problem, a)
                k = pick(vals, conds)
                if k >= 0 and better(float(vals[k]), float(conds[k]), best_val, best_cond):
                    best_val, best_cond, best_a = float(vals[k]), float(conds[k]), a[k].copy()
        if best_a is None:
            raise InputError("no cube-family layout meets the condition-number limit")
        return best_a, True, 3 * len(rest)

    # m > 5: improve one axis at a time over all 26 directions until no axis moves.
    rng = np.random.default_rng(seed)
    inits = [rng.integers(0, len(dirs), size=m) for _ in range(max(starts, 1))]
    scored = len(refs)
    for idx in inits:
        cur_v, cur_c = math.inf, math.inf
        improved = True
        while improved:
            improved = False
            for i in range(m):
                cand = np.repeat(idx[None, :], len(dirs), axis=0)
                cand[:, i] = np.arange(len(dirs))
                vals, conds = _batch_values(problem, dirs[cand])
                scored += len(dirs)
                k = pick(vals, conds)
                if k >= 0 and better(float(vals[k]), float(conds[k]), cur_v, cur_c):
                    cur_v, cur_c = float(vals[k]), float(conds[k])
                    idx = cand[k]
                    improved = True
        if better(cur_v, cur_c, best_val, best_cond):
            best_val, best_cond, best_a = cur_v, cur_c, dirs[idx].copy()
    if best_a is None:
        raise InputError("no cube-family layout meets the condition-number limit")
    return best_a, False, scored


def optimize(errors: AxisErrors | Sequence[float], criterion: str = "signed", *,
             estimator: str = "ols", family: str = "free", max_condition: float | None = None,
             seed: int = 0, starts: int = 16, compare_with: Sequence[Layout] | None = None
             ) -> OptimizeResult:
    """Find the layout of m = len(errors) axes with the smallest error under ``criterion``.

    ``family="free"``: ``starts`` random directions (uniform on the sphere, from
    ``numpy.random.default_rng(seed)``) plus the reference layouts (orthogonal + redundant axis,
    the paper's, tetrahedron, cone…) are each refined locally; the best feasible point wins, and
    every feasible reference also competes as it is, so the result is never worse than those.
    ``family="cube"``: axes along cube face normals, edges or diagonals, searched exhaustively
    for m ≤ 5. ``max_condition`` caps cond(A) (≥ 1). Same inputs and seed → same layout.
    ``compare_with`` (default: OxOyOzOx-type baseline, plus the paper's layout for m = 4) get
    their loss against the optimum.
    """
    crit = _check_criterion(criterion)
    est = _check_estimator(estimator)
    if family not in FAMILIES:
        raise InputError(f"family {family!r}: expected one of {', '.join(FAMILIES)}")
    fam: Family = family
    if max_condition is not None and not (math.isfinite(max_condition) and max_condition >= 1.0):
        raise InputError(f"max condition {max_condition!r}: must be a finite number ≥ 1 (no "
                         "layout has a condition number below 1)")
    if starts < 0:
        raise InputError("starts must be ≥ 0")
    errs = _coerce_errors(errors)
    m = errs.m
    sig = np.array(errs.std_mps2)
    if est == "wls" and np.any(sig <= 0.0):
        raise InputError("wls needs every standard deviation > 0 (an exact axis has infinite "
                         "weight)")
    scale = errs.scale_mps2 or 1.0
    problem = _Problem(
        d=np.array(errs.errors_mps2) / scale, sig=sig / scale,
        root_w=np.ones(m) if est == "ols" else scale / sig,
        patterns=sign_patterns(m) if crit == "worst" else None,
        criterion=crit, max_condition=max_condition)
    refs = _reference_layouts(m)

    nfev = 0
    if fam == "cube":
        best_a, exhaustive, nstarts = _cube_search(problem, m, seed, starts)
        message = ("exhaustive search of the cube family" if exhaustive
                   else "coordinate descent over the cube family (not exhaustive)")
    else:
        exhaustive = False
        rng = np.random.default_rng(seed)
        x_starts = [_vectors_x(r.matrix) for r in refs]
        for _ in range(starts):
            al = rng.uniform(-math.pi, math.pi, size=m)
            th = np.arccos(rng.uniform(-1.0, 1.0, size=m))
            x_starts.append(np.column_stack((al, th)).ravel())
        # Candidates: every start as it is and its local refinement; keep the best feasible.
        cands: list[FloatArray] = [r.matrix for r in refs]
        if errs.scale_mps2 > 0.0:
            for x0 in x_starts:
                x_end, used = _local(problem, x0)
                nfev += used
                cands.append(_angles_matrix(x_end))
        nstarts = len(x_starts)
        scored = [(problem.value(a), problem.cond(a), i) for i, a in enumerate(cands)
                  if problem.feasible(a)]
        if not scored:
            raise InputError("no layout found that meets the condition-number limit")
        best_v = min(s[0] for s in scored)
        # Among (numerical) ties prefer the better-conditioned layout, then the earlier one.
        tied = [s for s in scored if s[0] <= best_v * (1 + 1e-9) + 1e-15]
        best_a = cands[min(tied, key=lambda s: (s[1], s[2]))[2]]
        message = (f"best of {nstarts} local searches ({len(refs)} from reference layouts, "
                   f"{starts} from random starts) and the reference layouts themselves")

    layout = Layout.from_vectors(best_a, name=f"optimum-{fam}-{crit}")
    ev = evaluate(layout, errs, crit, est)
    base_layout = orthogonal_layout(m, "x")
    others = list(compare_with) if compare_with is not None else (
        [base_layout] + ([named_layout("paper")] if m == 4 else []))
    comparisons = []
    for other in others:
        if other.m != m:
            raise InputError(f"layout {other.name} has {other.m} axes, the errors {m}")
        comparisons.append(compare(evaluate(other, errs, crit, est), ev))
    base_ev = evaluate(base_layout, errs, crit, est)
    warnings: list[str] = []
    # Only without a limit: a result at a limit the user chose is a proper constrained optimum.
    if max_condition is None and ev.condition_number > DEGENERATE_CONDITION:
        warnings.append(
            f"the best layout found is near-degenerate (condition number "
            f"{ev.condition_number:.3g}), so its other errors are large and the {crit} "
            "criterion may have no proper optimum (signed has none when known biases nearly "
            "cancel); set a maximum condition number")
    return OptimizeResult(
        x=tuple(v for pair in layout.angles_deg for v in pair), fun=ev.error_mps2,
        layout=layout, evaluation=ev, criterion=crit, estimator=est, family=fam, seed=seed,
        max_condition=max_condition, success=not warnings,
        message=message if not warnings else f"{message}; near-degenerate result",
        nstarts=nstarts, nfev=nfev,
        exhaustive=exhaustive, baseline=base_layout.name,
        loss_percent=loss_percent(base_ev.error_mps2, ev.error_mps2, scale_mps2=errs.scale_mps2),
        comparisons=tuple(comparisons), warnings=tuple(warnings))
