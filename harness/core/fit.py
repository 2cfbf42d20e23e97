"""Passport estimators for one accelerometer axis on a tilt table.

Three methods share one result type (:class:`FitResult`):

- ``exact`` (default): linear least squares on [sin(α+φ), cos(α+φ), 1] — an exact
  reparametrisation of the model N = (g·sin(α+φ+Δα) + δa)/k, so noise-free data are recovered to
  machine precision; k = g/√(A²+B²), Δα = atan2(B, A), δa = C·k, with the covariance propagated
  through the analytic Jacobian of that map.
- ``paper``: the paper's linearised equation (1), g·cos·Δα + δa − (g·sin/k0)·dk = N·k0 − g·sin,
  kept for reproduction. Its Δα1 and Δα2 columns are identical, so it has one Δα column.
- ``nonlinear``: scipy.optimize.least_squares on the exact model started from the exact solution,
  with an optional robust loss for outliers.

Rows from several reversal mountings (reference: calibration notes §4) are solved jointly with a
common bias and scale; the table-zero, cube-face and sensor components of Δα are reported
separately only as far as the mountings present make them identifiable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from harness.core.errors import DesignError, IdentifiabilityError, InputError
from harness.core.model import STANDARD_GRAVITY_MPS2, _check_g

FloatArray = npt.NDArray[np.float64]
Method = Literal["exact", "paper", "nonlinear"]
METHODS: tuple[str, ...] = ("exact", "paper", "nonlinear")
LOSSES: tuple[str, ...] = ("linear", "soft_l1", "huber", "cauchy", "arctan")

#: Below this arc of table angles (degrees) the design is flagged as weaker than a half circle.
ARC_WARNING_DEG = 180.0
#: Above this condition number the design is flagged as near-singular.
CONDITION_WARNING = 1.0e3
#: A fitted scale factor outside this multiple of k0 means a wrong k0 or a channel that does
#: not see gravity; no passport is issued from it.
SCALE_RATIO_RANGE = (1.0 / 3.0, 3.0)
#: Relative singular-value threshold below which a design is rank-deficient.
_RANK_RTOL = 1.0e-10

COMPONENTS: tuple[str, str, str] = ("table_zero", "face", "sensor")


@dataclass(frozen=True)
class Mounting:
    """How one mounting turns the axis: the sign of gravity's projection and of each Δα part.

    The sensed acceleration is gravity_sign·g·sin(α + φ + s0·e0 + s1·e1 + s2·e2) with e0 the table
    zero, e1 the cube-face error (Δα1) and e2 the sensor's own misalignment (Δα2).
    """

    name: str
    gravity_sign: int
    table_zero_sign: int
    face_sign: int
    sensor_sign: int

    def __post_init__(self) -> None:
        signs = (self.gravity_sign, self.table_zero_sign, self.face_sign, self.sensor_sign)
        if any(s not in (-1, 1) for s in signs):
            raise InputError(f"mounting {self.name!r}: every sign must be +1 or -1, got {signs}")

    @property
    def phase_signs(self) -> tuple[int, int, int]:
        return (self.table_zero_sign, self.face_sign, self.sensor_sign)


#: The reversal sequences of the calibration notes §4 (the letters are the CSV's short names).
STANDARD_MOUNTINGS: dict[str, Mounting] = {
    m.name: m
    for m in (
        Mounting("A", 1, 1, 1, 1),  # baseline
        Mounting("B", -1, 1, -1, -1),  # cube turned 180° about the plate normal (yaw flip)
        Mounting("C", -1, 1, 1, -1),  # sensor remounted 180° about its face normal
        Mounting("D", 1, 1, -1, 1),  # both flips
    )
}
MOUNTING_ALIASES: dict[str, str] = {
    "baseline": "A",
    "yaw_flip": "B",
    "sensor_flip": "C",
    "both_flip": "D",
}


#: Above this k/k0 the fitted gravity amplitude is below 1/1000 of the nominal one: the number is
#: then the noise's, changing with every realisation and BLAS version, so it is not printed.
NO_SIGNAL_RATIO = 1000.0


def scale_off_nominal_message(ratio: float) -> str:
    """Why a fitted scale factor k = ratio·k0 is refused, in words a station engineer can act on."""
    if not ratio <= NO_SIGNAL_RATIO:  # NaN too: no amplitude at all
        return (f"the channel shows no gravity signal (fitted amplitude below 1/"
                f"{NO_SIGNAL_RATIO:.0f} of the nominal): a dead, saturated or disconnected "
                "channel, or a wrong k0 (ADC data rate, PGA, VDD, sensitivity)")
    return (f"fitted scale factor is {ratio:.2g} × k0, outside "
            f"[{SCALE_RATIO_RANGE[0]:.3g}, {SCALE_RATIO_RANGE[1]:.3g}]: wrong k0 (ADC data rate, "
            "PGA, VDD, sensitivity) or a channel that does not see gravity")


def _check_scale(result: FitResult) -> FitResult:
    ratio = result.values["scale_mps2_per_code"] / result.k0_mps2_per_code
    if not SCALE_RATIO_RANGE[0] <= ratio <= SCALE_RATIO_RANGE[1]:
        raise InputError(scale_off_nominal_message(ratio))
    return result


def resolve_mounting(name: str, table: Mapping[str, Mounting] | None = None) -> Mounting:
    """The mounting called ``name`` in ``table`` (default: the standard reversal set)."""
    table = STANDARD_MOUNTINGS if table is None else table
    key = MOUNTING_ALIASES.get(name, name) if table is STANDARD_MOUNTINGS else name
    try:
        return table[key]
    except KeyError:
        known = ", ".join(sorted(table) + (sorted(MOUNTING_ALIASES) if table is STANDARD_MOUNTINGS
                                           else []))
        raise InputError(f"mounting {name!r}: expected one of {known}") from None


@dataclass(frozen=True)
class MisalignmentComponent:
    """One identifiable linear combination of (table zero, face, sensor) Δα parts, in degrees."""

    label: str
    coefficients: tuple[float, float, float]
    value_deg: float
    u_deg: float


@dataclass(frozen=True)
class DesignDiagnostics:
    """What the angle set can and cannot tell, independent of the data's noise realisation.

    ``predicted_std`` holds the standard deviations that the design implies for white noise of
    ``noise_code_std`` codes per row (the Cramér–Rao bound); ``correlation`` is ordered like
    :attr:`FitResult.names`. The condition number is that of the (weighted) design matrix
    whose columns are scaled to a unit largest entry.
    """

    condition_number: float
    correlation: FloatArray
    predicted_std: dict[str, float]
    noise_code_std: float
    arc_deg: float
    distinct_angles: int
    warnings: tuple[str, ...]

    def to_dict(self, names: Sequence[str]) -> dict[str, Any]:
        return {
            "condition_number": self.condition_number,
            "arc_deg": self.arc_deg,
            "distinct_angles": self.distinct_angles,
            "noise_code_std": self.noise_code_std,
            "predicted_std": dict(self.predicted_std),
            "correlation": {
                "names": list(names),
                "matrix": [[float(v) for v in row] for row in self.correlation],
            },
            "warnings": list(self.warnings),
        }


@dataclass(frozen=True)
class FitResult:
    """Estimated error coefficients of one axis with covariance and diagnostics.

    ``names`` orders ``covariance``: always ``bias_mps2`` (m/s²), ``scale_mps2_per_code``
    ((m/s²)/code), ``misalignment_deg`` (degrees), then ``k2_per_mps2`` (1/(m/s²)) and
    ``drift_mps2_per_s`` (m/s² per second) when those terms were fitted. ``misalignment_deg`` is
    the total phase error of the first mounting in the data; ``misalignment_measures`` says
    which sum of parts that is, and ``components`` lists every combination the mountings
    identify.
    """

    method: str
    names: tuple[str, ...]
    values: dict[str, float]
    covariance: FloatArray
    k0_mps2_per_code: float
    g_mps2: float
    residuals_code: FloatArray
    residual_rms_mps2: float
    n: int
    dof: int
    design: DesignDiagnostics
    misalignment_measures: str
    components: tuple[MisalignmentComponent, ...]
    mountings: tuple[str, ...]
    success: bool = True
    message: str = ""
    nfev: int = 0
    extras: dict[str, Any] = field(default_factory=dict)

    def value(self, name: str) -> float:
        if name == "scale_error_ppm":
            return (self.values["scale_mps2_per_code"] / self.k0_mps2_per_code - 1.0) * 1e6
        return self.values[name]

    def uncertainty(self, name: str) -> float:
        if name == "scale_error_ppm":
            return self.uncertainty("scale_mps2_per_code") / self.k0_mps2_per_code * 1e6
        i = self.names.index(name)
        return float(math.sqrt(max(self.covariance[i, i], 0.0)))

    @property
    def condition_number(self) -> float:
        return self.design.condition_number

    def parameters(self) -> dict[str, float]:
        """The number names of docs/design.md with their ``_u`` uncertainties and fit quality."""
        out: dict[str, float] = {}
        for name in ("bias_mps2", "scale_mps2_per_code", "scale_error_ppm", "misalignment_deg",
                     *self.names[3:]):
            out[name] = self.value(name)
            out[name + "_u"] = self.uncertainty(name)
        out["residual_rms_mps2"] = self.residual_rms_mps2
        out["n"] = self.n
        out["condition_number"] = self.condition_number
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.parameters(),
            "method": self.method,
            "misalignment_measures": self.misalignment_measures,
            "components": [
                {"label": c.label, "coefficients": list(c.coefficients),
                 "value_deg": c.value_deg, "u_deg": c.u_deg}
                for c in self.components
            ],
            "mountings": list(self.mountings),
        }


@dataclass(frozen=True)
class Sweep:
    """Validated rows of one axis: table angle, codes and the optional per-row columns.

    ``gravity_sign`` and ``phase_signs`` (n×3) come from each row's mounting.
    """

    angle_deg: FloatArray
    code: FloatArray
    phase_deg: FloatArray
    t_s: FloatArray | None
    code_std: FloatArray | None
    mounting: tuple[str, ...]
    gravity_sign: FloatArray
    phase_signs: FloatArray

    @property
    def n(self) -> int:
        return int(self.code.shape[0])

    @property
    def theta_rad(self) -> FloatArray:
        return np.radians(self.angle_deg + self.phase_deg)

    def weights(self) -> FloatArray:
        if self.code_std is None:
            return np.ones(self.n)
        return np.asarray(1.0 / self.code_std**2, dtype=np.float64)


def _as_vector(name: str, value: npt.ArrayLike, n: int | None) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected numbers") from None
    if n is not None and arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.ndim != 1:
        raise InputError(f"{name}: expected a one-dimensional sequence, got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise InputError(f"{name}: expected {n} values, got {arr.shape[0]}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise InputError(f"{name}: row {int(bad[0])} is {arr[bad[0]]!r}, expected a finite number")
    return arr


def make_sweep(
    angle_deg: npt.ArrayLike,
    code: npt.ArrayLike,
    *,
    phase_deg: npt.ArrayLike = 0.0,
    t_s: npt.ArrayLike | None = None,
    code_std: npt.ArrayLike | None = None,
    mounting: Sequence[str] | str | None = None,
    mountings: Mapping[str, Mounting] | None = None,
) -> Sweep:
    """Check and bundle one axis's rows; raises InputError naming the bad argument and row."""
    angle = _as_vector("angle_deg", angle_deg, None)
    n = angle.shape[0]
    codes = _as_vector("code", code, n)
    phase = _as_vector("phase_deg", phase_deg, n)
    t = None if t_s is None else _as_vector("t_s", t_s, n)
    std = None if code_std is None else _as_vector("code_std", code_std, n)
    if std is not None and np.any(std <= 0):
        row = int(np.flatnonzero(std <= 0)[0])
        raise InputError(f"code_std: row {row} is {std[row]!r}, expected a positive number")
    if mounting is None or isinstance(mounting, str):
        labels = (mounting or "A",) * n
    else:
        labels = tuple(str(m) for m in mounting)
        if len(labels) != n:
            raise InputError(f"mounting: expected {n} labels, got {len(labels)}")
    table = {name: resolve_mounting(name, mountings) for name in dict.fromkeys(labels)}
    if len(table) == 1:  # one mounting, as in most sweeps: no lookup per row
        (only,) = table.values()
        gsign = np.full(n, float(only.gravity_sign))
        psigns = np.tile(np.array(only.phase_signs, dtype=np.float64), (n, 1))
    else:
        gsign = np.array([table[m].gravity_sign for m in labels], dtype=np.float64)
        psigns = np.array([table[m].phase_signs for m in labels], dtype=np.float64).reshape(n, 3)
    return Sweep(angle, codes, phase, t, std, labels, gsign, psigns)


# ---------------------------------------------------------------------------------------------
# Design matrix and diagnostics


def exact_design(sweep: Sweep, *, k2: bool = False, drift: bool = False) -> FloatArray:
    """Columns [s·sin θ, s·cos θ, 1, (sin² θ), (t)] of the exact linear model, θ = α + φ."""
    theta = sweep.theta_rad
    s = sweep.gravity_sign
    cols = [s * np.sin(theta), s * np.cos(theta), np.ones(sweep.n)]
    if k2:
        cols.append(np.sin(theta) ** 2)
    if drift:
        if sweep.t_s is None:
            raise InputError("drift term requested but no t_s column was given")
        cols.append(sweep.t_s)
    return np.column_stack(cols)


def _arc_deg(theta_deg: FloatArray) -> tuple[float, int]:
    """Span of the distinct directions (360° minus the largest circular gap) and their count."""
    # round, then wrap again: 359.9999999999 and -1e-12 round to 360.0, which is the 0° direction
    u = np.unique(np.mod(np.round(np.mod(theta_deg, 360.0), 9), 360.0))
    if u.size < 2:
        return 0.0, int(u.size)
    gaps = np.diff(np.concatenate([u, [u[0] + 360.0]]))
    return float(360.0 - gaps.max()), int(u.size)


def _check_rank(x: FloatArray, names: Sequence[str]) -> float:
    """Condition number of column-scaled x; DesignError when x cannot identify every column."""
    scale = np.max(np.abs(x), axis=0)
    if np.any(scale == 0):
        raise DesignError(f"design: column {names[int(np.argmin(scale))]} is identically zero")
    sv = np.linalg.svd(x / scale, compute_uv=False)
    # svd returns min(rows, columns) values: fewer rows than columns is rank-deficient too
    rank = int(np.sum(sv > _RANK_RTOL * sv[0]))
    if rank < x.shape[1]:
        raise DesignError(
            f"design is rank-deficient ({rank} of {len(names)} "
            f"columns identifiable): the angles cannot separate {', '.join(names)}"
        )
    return float(sv[0] / sv[-1])


def _diagnostics(
    xw: FloatArray,
    jac: FloatArray,
    names: Sequence[str],
    sweep: Sweep,
    noise_code_std: float,
    covariance: FloatArray,
    condition: float,
) -> DesignDiagnostics:
    info_inv = _normal_inverse(xw)
    crb = noise_code_std**2 * (jac @ info_inv @ jac.T)
    predicted = {n: float(math.sqrt(max(crb[i, i], 0.0))) for i, n in enumerate(names)}
    shape_cov = jac @ info_inv @ jac.T
    d = np.sqrt(np.clip(np.diag(shape_cov), 1e-300, None))
    corr = shape_cov / np.outer(d, d)
    arc, distinct = _arc_deg(np.degrees(sweep.theta_rad))
    warnings: list[str] = []
    if arc < ARC_WARNING_DEG:
        warnings.append(
            f"arc of {arc:.1f}° is below {ARC_WARNING_DEG:.0f}°: bias, scale and misalignment are "
            f"strongly correlated; a full circle or reversal mountings identify them better"
        )
    if condition > CONDITION_WARNING:
        warnings.append(f"design is near-singular (condition number {condition:.3g})")
    return DesignDiagnostics(
        condition_number=condition,
        correlation=corr,
        predicted_std=predicted,
        noise_code_std=float(noise_code_std),
        arc_deg=arc,
        distinct_angles=distinct,
        warnings=tuple(warnings),
    )


def _names(k2: bool, drift: bool) -> tuple[str, ...]:
    names = ["bias_mps2", "scale_mps2_per_code", "misalignment_deg"]
    if k2:
        names.append("k2_per_mps2")
    if drift:
        names.append("drift_mps2_per_s")
    return tuple(names)


def _exact_to_physical(beta: FloatArray, g: float, k2: bool, drift: bool
                       ) -> tuple[FloatArray, FloatArray]:
    """Map LS coefficients (A, B, C, [E], [F]) to physical values and their Jacobian."""
    a, b, c = beta[0], beta[1], beta[2]
    r2 = a * a + b * b
    r = math.sqrt(r2)
    r3 = r * r * r  # the Jacobian divides by r³: it must neither vanish nor underflow
    if not (r3 > 0 and math.isfinite(g / r3)):
        raise InputError("code: the sweep has no sin/cos (gravity) component, so the scale factor "
                         "is undefined; is the channel dead?")
    k = g / r
    dk = np.zeros(beta.size)
    dk[0], dk[1] = -g * a / r**3, -g * b / r**3
    vals = [c * k, k, math.degrees(math.atan2(b, a))]
    jac = [c * dk, dk]
    dang = np.zeros(beta.size)
    dang[0], dang[1] = math.degrees(-b / r2), math.degrees(a / r2)
    jac[0] = jac[0].copy()
    jac[0][2] = k
    jac.append(dang)
    i = 3
    if k2:
        e = beta[i]
        row = e / g**2 * dk
        row[i] = k / g**2
        vals.append(e * k / g**2)
        jac.append(row)
        i += 1
    if drift:
        f = beta[i]
        row = f * dk
        row[i] = k
        vals.append(f * k)
        jac.append(row)
    return np.array(vals), np.array(jac)


def _normal_inverse(x: FloatArray) -> FloatArray:
    """(xᵀx)⁻¹ from the SVD of column-scaled x.

    inv(xᵀx) squares the condition number: a design that passes the rank test (cond up to
    1e10) could still make it raise LinAlgError or return noise. DesignError when x is singular.
    """
    scale = np.max(np.abs(x), axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    _, sv, vt = np.linalg.svd(x / scale, full_matrices=False)
    if sv.size < x.shape[1] or not sv[-1] > _RANK_RTOL * sv[0]:
        raise DesignError("design is rank-deficient: its information matrix is singular")
    inner = (vt.T / sv**2) @ vt
    return np.asarray(inner / np.outer(scale, scale), dtype=np.float64)


def _lstsq(x: FloatArray, y: FloatArray) -> FloatArray:
    beta, *_ = np.linalg.lstsq(x, y, rcond=None)
    return np.asarray(beta, dtype=np.float64)


def _scaled_cov(resid_w: FloatArray, info_inv: FloatArray, dof: int) -> tuple[FloatArray, float]:
    s2 = float(resid_w @ resid_w) / dof if dof > 0 else 0.0
    return s2 * info_inv, s2


# ---------------------------------------------------------------------------------------------
# Public entry point


def fit(
    angle_deg: npt.ArrayLike,
    code: npt.ArrayLike,
    *,
    k0_mps2_per_code: float,
    g_mps2: float = STANDARD_GRAVITY_MPS2,
    phase_deg: npt.ArrayLike = 0.0,
    t_s: npt.ArrayLike | None = None,
    code_std: npt.ArrayLike | None = None,
    mounting: Sequence[str] | str | None = None,
    mountings: Mapping[str, Mounting] | None = None,
    method: str = "exact",
    k2: bool = False,
    drift: bool = False,
    loss: str = "linear",
    f_scale_code: float = 1.0,
    noise_code_std: float | None = None,
    split_misalignment: bool = False,
) -> FitResult:
    """Fit one axis's sweep; see the module docstring for the methods.

    Uncertainties are the LS covariance scaled by the residual variance (weighted by 1/code_std²
    when ``code_std`` is given). ``noise_code_std`` sets the per-row white noise for the design's
    predicted standard deviations (default: the residual standard deviation, or 1 code for a
    noise-free fit). ``split_misalignment`` asks for Δα1 and Δα2 separately; it raises
    IdentifiabilityError unless the mountings in the data identify them.
    """
    if method not in METHODS:
        raise InputError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    if loss not in LOSSES:
        raise InputError(f"loss {loss!r}: expected one of {', '.join(LOSSES)}")
    if loss != "linear" and method != "nonlinear":
        raise InputError(f"loss {loss!r} needs method 'nonlinear'")
    if not (math.isfinite(f_scale_code) and f_scale_code > 0):
        raise InputError(f"f_scale_code {f_scale_code!r}: expected a positive finite number")
    if not (math.isfinite(k0_mps2_per_code) and k0_mps2_per_code > 0):
        raise InputError(f"k0 {k0_mps2_per_code!r}: expected a positive finite number")
    _check_g(g_mps2)
    sweep = make_sweep(angle_deg, code, phase_deg=phase_deg, t_s=t_s, code_std=code_std,
                       mounting=mounting, mountings=mountings)
    names = _names(k2, drift)
    _, distinct = _arc_deg(np.degrees(sweep.theta_rad))
    if distinct < 3:
        raise DesignError(f"design has {distinct} distinct angle(s): at least 3 are needed")
    present = tuple(dict.fromkeys(sweep.mounting))
    if sweep.n <= len(names) + (len(present) - 1):
        raise DesignError(f"design has {sweep.n} rows for {len(names)} parameters: too few")
    if len(present) > 1:
        if method == "paper":
            raise InputError("method 'paper' takes one mounting; use 'exact' for reversal data")
        return _check_scale(_fit_reversal(sweep, present, names, k0_mps2_per_code, g_mps2, k2,
                                          drift, loss, f_scale_code, noise_code_std,
                                          split_misalignment, method))
    if split_misalignment:
        raise IdentifiabilityError(
            "misalignment: one mounting measures only table_zero+face+sensor (Δα1+Δα2 and the "
            "table zero share one column); add reversal mountings to split them"
        )
    if method == "paper":
        return _check_scale(_fit_paper(sweep, present, k0_mps2_per_code, g_mps2, k2, drift,
                                       noise_code_std))
    exact = _check_scale(_fit_exact(sweep, present, names, k0_mps2_per_code, g_mps2, k2, drift,
                                    noise_code_std))
    if method == "exact":
        return exact
    return _fit_nonlinear_single(exact, sweep, names, k0_mps2_per_code, g_mps2, k2, drift, loss,
                                 f_scale_code, noise_code_std)


def _single_component(sweep: Sweep, res_vals: FloatArray, cov: FloatArray
                      ) -> tuple[MisalignmentComponent]:
    signs = sweep.phase_signs[0]
    return (MisalignmentComponent(_label(signs), (float(signs[0]), float(signs[1]),
                                                  float(signs[2])),
                                  float(res_vals[2]), float(math.sqrt(max(cov[2, 2], 0.0)))),)


def _fit_exact(sweep: Sweep, present: tuple[str, ...], names: tuple[str, ...], k0: float,
               g: float, k2: bool, drift: bool, noise_code_std: float | None) -> FitResult:
    x = exact_design(sweep, k2=k2, drift=drift)
    sw = np.sqrt(sweep.weights())
    xw = x * sw[:, None]
    yw = sweep.code * sw
    lin_names = ["sin", "cos", "offset", *(["k2"] if k2 else []), *(["drift"] if drift else [])]
    condition = _check_rank(xw, lin_names)
    beta = _lstsq(xw, yw)
    resid = sweep.code - x @ beta
    dof = sweep.n - x.shape[1]
    info_inv = _normal_inverse(xw)
    cov_lin, s2 = _scaled_cov(resid * sw, info_inv, dof)
    vals, jac = _exact_to_physical(beta, g, k2, drift)
    cov = jac @ cov_lin @ jac.T
    k = vals[1]
    noise = _noise_for_prediction(noise_code_std, sweep, s2)
    diag = _diagnostics(xw, jac, names, sweep, noise, cov, condition)
    return FitResult(
        method="exact", names=names, values=dict(zip(names, map(float, vals), strict=True)),
        covariance=cov, k0_mps2_per_code=k0, g_mps2=g, residuals_code=resid,
        residual_rms_mps2=float(k * math.sqrt(np.mean(resid**2))), n=sweep.n, dof=dof,
        design=diag, misalignment_measures=_label(sweep.phase_signs[0]),
        components=_single_component(sweep, vals, cov), mountings=present,
    )


def _noise_for_prediction(noise_code_std: float | None, sweep: Sweep, s2: float) -> float:
    if noise_code_std is not None:
        if not (math.isfinite(noise_code_std) and noise_code_std > 0):
            raise InputError(f"noise_code_std {noise_code_std!r}: expected a positive number")
        return float(noise_code_std)
    if sweep.code_std is not None:
        return 1.0  # rows are already whitened by their code_std
    return math.sqrt(s2) if s2 > 0 else 1.0


def _fit_paper(sweep: Sweep, present: tuple[str, ...], k0: float, g: float, k2: bool,
               drift: bool, noise_code_std: float | None) -> FitResult:
    """The paper's equation (1), solved for (Δα [rad], δa, dk) in m/s² units per row."""
    theta = sweep.theta_rad
    s = sweep.gravity_sign
    cols = [s * g * np.cos(theta), np.ones(sweep.n), -s * g * np.sin(theta) / k0]
    lin_names = ["misalignment", "bias", "dk"]
    if k2:
        cols.append((g * np.sin(theta)) ** 2)
        lin_names.append("k2")
    if drift:
        if sweep.t_s is None:
            raise InputError("drift term requested but no t_s column was given")
        cols.append(sweep.t_s)
        lin_names.append("drift")
    x = np.column_stack(cols)
    y = sweep.code * k0 - s * g * np.sin(theta)
    sw = np.sqrt(sweep.weights()) / k0  # code_std is in codes; rows are in m/s²
    xw, yw = x * sw[:, None], y * sw
    condition = _check_rank(xw, lin_names)
    beta = _lstsq(xw, yw)
    resid_mps2 = y - x @ beta
    dof = sweep.n - x.shape[1]
    info_inv = _normal_inverse(xw)
    cov_lin, s2 = _scaled_cov(resid_mps2 * sw, info_inv, dof)
    names = _names(k2, drift)
    # reorder (Δα rad, δa, dk, ...) → (δa, k, Δα deg, ...)
    jac = np.zeros((len(names), x.shape[1]))
    jac[0, 1] = 1.0
    jac[1, 2] = 1.0
    jac[2, 0] = math.degrees(1.0)
    for i in range(3, x.shape[1]):
        jac[i, i] = 1.0
    vals = jac @ beta + np.array([0.0, k0, 0.0, *([0.0] * (x.shape[1] - 3))])
    cov = jac @ cov_lin @ jac.T
    resid_code = resid_mps2 / k0
    noise = _noise_for_prediction(noise_code_std, sweep, s2)
    diag = _diagnostics(xw, jac, names, sweep, noise, cov, condition)
    return FitResult(
        method="paper", names=names, values=dict(zip(names, map(float, vals), strict=True)),
        covariance=cov, k0_mps2_per_code=k0, g_mps2=g, residuals_code=resid_code,
        residual_rms_mps2=float(math.sqrt(np.mean(resid_mps2**2))), n=sweep.n, dof=dof,
        design=diag, misalignment_measures=_label(sweep.phase_signs[0]),
        components=_single_component(sweep, vals, cov), mountings=present,
    )


# ---------------------------------------------------------------------------------------------
# Nonlinear refinement (single mounting and joint reversal fit)


def _model_codes(params: FloatArray, sweep: Sweep, phase_rad: FloatArray, g: float, k2: bool,
                 drift: bool) -> FloatArray:
    bias, k = params[0], params[1]
    a = sweep.gravity_sign * g * np.sin(sweep.theta_rad + phase_rad)
    sensed = a + bias
    i = 2
    if k2:
        sensed = sensed + params[i] * a**2
        i += 1
    if drift:
        assert sweep.t_s is not None
        sensed = sensed + params[i] * sweep.t_s
    return np.asarray(sensed / k, dtype=np.float64)


def _run_least_squares(
    sweep: Sweep, n_phase: int, phase_of: Any, p0: FloatArray, g: float, k2: bool, drift: bool,
    loss: str, f_scale: float,
) -> tuple[Any, FloatArray, float]:
    """Solve for (bias, k, [K2], [drift], phase params...) and return (result, cov, s²)."""
    sw = np.sqrt(sweep.weights())
    n_lin = p0.size - n_phase

    def residuals(p: FloatArray) -> FloatArray:
        return np.asarray((_model_codes(p[:n_lin], sweep, phase_of(p[n_lin:]), g, k2, drift)
                           - sweep.code) * sw, dtype=np.float64)

    x_scale = np.abs(p0) + np.where(np.arange(p0.size) == 1, abs(p0[1]) * 1e-3, 1e-6)
    # imported here: scipy.optimize costs a third of a second, and only this method needs it
    from scipy.optimize import least_squares

    res = least_squares(residuals, p0, method="trf", loss=loss, f_scale=f_scale,
                        x_scale=x_scale, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200)
    jac = np.asarray(res.jac, dtype=np.float64)
    dof = sweep.n - p0.size
    r = np.asarray(res.fun, dtype=np.float64)
    if loss != "linear":
        # A robust fit's uncertainty is that of its inliers: rows within 3 robust standard
        # deviations (MAD), with the plain Jacobian — the outliers' residuals would inflate it.
        s_rob = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        keep = np.abs(r) <= 3.0 * s_rob if s_rob > 0 else np.ones(r.size, dtype=bool)
        jac = _plain_jacobian(np.asarray(res.x, dtype=np.float64), sweep, phase_of, g, k2,
                              drift, n_phase)[keep]
        r = r[keep]
        dof = int(keep.sum()) - p0.size
    s2 = float(r @ r) / dof if dof > 0 else 0.0
    try:
        cov = s2 * _normal_inverse(jac)
    except (DesignError, np.linalg.LinAlgError):
        raise DesignError("nonlinear fit: the Jacobian is singular at the solution") from None
    return res, cov, s2


def _fit_nonlinear_single(exact: FitResult, sweep: Sweep, names: tuple[str, ...], k0: float,
                          g: float, k2: bool, drift: bool, loss: str, f_scale: float,
                          noise_code_std: float | None) -> FitResult:
    # parameter vector: bias, k, [K2], [drift], Δα (rad)
    order = [0, 1, *range(3, len(names)), 2]
    p0 = np.array([exact.values[names[i]] for i in order])
    p0[-1] = math.radians(p0[-1])

    def phase_of(p: FloatArray) -> FloatArray:
        return np.full(sweep.n, p[0])

    res, cov_p, s2 = _run_least_squares(sweep, 1, phase_of, p0, g, k2, drift, loss, f_scale)
    jac = np.zeros((len(names), p0.size))
    for out_i, p_i in enumerate(order):
        jac[p_i, out_i] = 1.0
    jac[2, -1] = math.degrees(1.0)
    vals = jac @ res.x
    cov = jac @ cov_p @ jac.T
    resid = sweep.code - _model_codes(res.x[:-1], sweep, phase_of(res.x[-1:]), g, k2, drift)
    noise = _noise_for_prediction(noise_code_std, sweep, s2)
    jw = np.asarray(res.jac) if loss == "linear" else _plain_jacobian(res.x, sweep, phase_of, g,
                                                                      k2, drift, 1)
    diag = _diagnostics(jw, jac, names, sweep, noise, cov, exact.condition_number)
    return FitResult(
        method="nonlinear", names=names, values=dict(zip(names, map(float, vals), strict=True)),
        covariance=cov, k0_mps2_per_code=k0, g_mps2=g, residuals_code=resid,
        residual_rms_mps2=float(vals[1] * math.sqrt(np.mean(resid**2))), n=sweep.n,
        dof=sweep.n - p0.size, design=diag, misalignment_measures=exact.misalignment_measures,
        components=_single_component(sweep, vals, cov), mountings=exact.mountings,
        success=bool(res.success), message=str(res.message), nfev=int(res.nfev),
    )


def _plain_jacobian(p: FloatArray, sweep: Sweep, phase_of: Any, g: float, k2: bool, drift: bool,
                    n_phase: int) -> FloatArray:
    """Weighted Jacobian of the plain (non-robust) residuals, by central differences."""
    sw = np.sqrt(sweep.weights())
    n_lin = p.size - n_phase
    cols = []
    for i in range(p.size):
        h = 1e-6 * max(abs(p[i]), 1e-3 if i != 1 else abs(p[1]))
        up, dn = p.copy(), p.copy()
        up[i] += h
        dn[i] -= h
        f_up = _model_codes(up[:n_lin], sweep, phase_of(up[n_lin:]), g, k2, drift)
        f_dn = _model_codes(dn[:n_lin], sweep, phase_of(dn[n_lin:]), g, k2, drift)
        cols.append((f_up - f_dn) / (2 * h) * sw)
    return np.column_stack(cols)


def _rref(m: FloatArray, tol: float = 1e-9) -> FloatArray:
    a = m.astype(np.float64).copy()
    rows, cols = a.shape
    r = 0
    for c in range(cols):
        if r >= rows:
            break
        piv = r + int(np.argmax(np.abs(a[r:, c])))
        if abs(a[piv, c]) < tol:
            continue
        a[[r, piv]] = a[[piv, r]]
        a[r] /= a[r, c]
        for i in range(rows):
            if i != r:
                a[i] -= a[i, c] * a[r]
        r += 1
    a[np.abs(a) < tol] = 0.0
    return a[:r]


def _label(coeffs: FloatArray) -> str:
    parts = []
    for name, c in zip(COMPONENTS, coeffs, strict=True):
        if c == 0:
            continue
        sign = "-" if c < 0 else "+"
        mag = "" if abs(abs(c) - 1) < 1e-12 else f"{abs(c):g}*"
        parts.append(f"{sign}{mag}{name}")
    text = "".join(parts)
    return text[1:] if text.startswith("+") else text


def _fit_reversal(sweep: Sweep, present: tuple[str, ...], names: tuple[str, ...], k0: float,
                  g: float, k2: bool, drift: bool, loss: str, f_scale: float,
                  noise_code_std: float | None, split: bool, method: str) -> FitResult:
    """Joint fit of several mountings (always on the exact model: nonlinear least squares with
    a common bias and scale); ``method`` only labels the result."""
    signs = np.array([sweep.phase_signs[sweep.mounting.index(m)] for m in present])
    # identifiable directions of (e0, e1, e2): an orthonormal basis of the sign rows' span
    _, sv, vt = np.linalg.svd(signs)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    basis = vt[:rank].T  # 3 × r
    rref = _rref(signs)
    if split and not all(np.count_nonzero(row) == 1 for row in rref):
        measured = ", ".join(_label(row) for row in rref)
        raise IdentifiabilityError(
            f"misalignment: mountings {', '.join(present)} identify only {measured}; "
            "add a mounting that reverses the missing part"
        )
    # starting values: an exact linear fit per mounting gives its phase, k and bias
    starts = []
    for m in present:
        rows = np.array([lab == m for lab in sweep.mounting])
        sub = Sweep(sweep.angle_deg[rows], sweep.code[rows], sweep.phase_deg[rows],
                    None if sweep.t_s is None else sweep.t_s[rows],
                    None if sweep.code_std is None else sweep.code_std[rows],
                    tuple(m for _ in range(int(rows.sum()))), sweep.gravity_sign[rows],
                    sweep.phase_signs[rows])
        try:
            starts.append(_fit_exact(sub, (m,), _names(False, False), k0, g, False, False, None))
        except DesignError as exc:
            raise DesignError(f"mounting {m}: {exc}") from None
    phases = np.radians([s.values["misalignment_deg"] for s in starts])
    c0, *_ = np.linalg.lstsq(signs @ basis, phases, rcond=None)
    lin0 = [float(np.mean([s.values["bias_mps2"] for s in starts])),
            float(np.mean([s.values["scale_mps2_per_code"] for s in starts]))]
    lin0 += [0.0] * (len(names) - 3)  # K2 and drift start from zero
    p0 = np.array([*lin0, *c0])
    row_e = sweep.phase_signs @ basis  # n × r: phase of each row = row_e · c

    def phase_of(c: FloatArray) -> FloatArray:
        return np.asarray(row_e @ c, dtype=np.float64)

    res, cov_p, s2 = _run_least_squares(sweep, rank, phase_of, p0, g, k2, drift, loss, f_scale)
    n_lin = len(lin0)
    first = signs[0] @ basis  # total phase of the first mounting
    jac = np.zeros((len(names), p0.size))
    jac[0, 0] = jac[1, 1] = 1.0
    jac[2, n_lin:] = math.degrees(1.0) * first
    for i in range(3, len(names)):
        jac[i, i - 1] = 1.0
    vals = jac @ res.x
    cov = jac @ cov_p @ jac.T
    comps = []
    for row in rref:
        g_row = np.zeros(p0.size)
        g_row[n_lin:] = math.degrees(1.0) * (row @ basis)
        comps.append(MisalignmentComponent(
            _label(row), (float(row[0]), float(row[1]), float(row[2])),
            float(g_row @ res.x), float(math.sqrt(max(float(g_row @ cov_p @ g_row), 0.0)))))
    resid = sweep.code - _model_codes(res.x[:n_lin], sweep, phase_of(res.x[n_lin:]), g, k2, drift)
    jw = _plain_jacobian(res.x, sweep, phase_of, g, k2, drift, rank)
    condition = _check_rank(jw, [*names[:2], *names[3:], *[f"phase{i}" for i in range(rank)]])
    noise = _noise_for_prediction(noise_code_std, sweep, s2)
    diag = _diagnostics(jw, jac, names, sweep, noise, cov, condition)
    return FitResult(
        method=method, names=names, values=dict(zip(names, map(float, vals), strict=True)),
        covariance=cov, k0_mps2_per_code=k0, g_mps2=g, residuals_code=resid,
        residual_rms_mps2=float(vals[1] * math.sqrt(np.mean(resid**2))), n=sweep.n,
        dof=sweep.n - p0.size, design=diag, misalignment_measures=_label(signs[0]),
        components=tuple(comps), mountings=present, success=bool(res.success),
        message=str(res.message), nfev=int(res.nfev),
    )
