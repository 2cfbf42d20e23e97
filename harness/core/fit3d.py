"""The exact 3-D estimator of one accelerometer axis from rows of several mountings.

Axis i with unit sensitivity direction s (cube frame), bias b (m/s²) and scale k ((m/s²)/code)
reads, at specific force f = g·u (m/s², :mod:`harness.core.frames`),

    N = (s·f + b)/k = w·f + c,   w = s/k (codes per m/s²),   c = b/k (codes),

which is linear in the four unknowns (w, c): ordinary (or weighted) linear least squares on
the design X = [f_x, f_y, f_z, 1] is exact, like :mod:`harness.core.fit`'s in-plane ``exact``
method, and k = 1/|w|, s = w/|w|, b = c/|w|. The solve uses the SVD of the column-scaled,
whitened design (never the normal equations).

Identifiability. If the rows' f directions span only a plane (one tilt plane: A, or A with its
reversals B–D), w's component along the plane's normal is not seen by gravity. Then k, s and b
are not defined in 3-D, and :func:`fit_axis_3d` refuses: it raises
:class:`~harness.core.errors.IdentifiabilityError` with one line naming the unknown direction
(no in-plane projection is returned, so nothing downstream can mistake it for the axis).

Covariance. ``covariance="residual"`` (default, as today's fit): s²·(XᵀWX)⁻¹ with
s² = Σ(r_j/σ_j)²/(n − 4), i.e. the weights give the rows' relative accuracy and the residuals
the absolute level. ``"absolute"``: (XᵀWX)⁻¹ with W = diag(1/σ_j²) from ``code_std`` (or from
``noise_code_std`` for every row), trusting the stated noise. The Cramér–Rao bound for the
design is the same matrix for a stated noise: ``noise_code_std`` if given, else the rows'
``code_std``, else the residual s (then it equals the residual-scaled covariance).

Derived uncertainties propagate the 4×4 covariance through the Jacobian at the estimate:
∂k/∂w = −w/|w|³, ∂b/∂w = −c·w/|w|³, ∂b/∂c = 1/|w|, ∂s/∂w = (I − s·sᵀ)/|w|. The direction's
uncertainty is an angle: the RMS angle between the estimated and the true direction,
√trace(Cov s) (radians, reported in degrees), the quadrature sum of the two tilts of s.

Second-order nonlinearity (``k2=True``). The model becomes

    N = (s·f + K2·(s·f)² + b)/k = w·f + c + K2·(w·f)²/|w|,   K2 in (m/s²)⁻¹,

no longer linear in (w, c, K2). It is solved exactly by Gauss–Newton on the full model, started
from the linear solution with K2 = 0 (each step the same column-scaled SVD solve of the
whitened Jacobian), and its covariance is that of the five parameters (w, c, K2) from the full
Jacobian at the solution; the 4×4 (w, c) block is the marginal ``covariance``, so k, s and b
carry K2's correlation with them. K2 is identifiable only when the axis is driven to negative
accelerations: over an arc where s·f stays ≥ 0 (the paper's 0…90° in A, or any mounting whose
up vectors keep a positive component along the axis) (s·f)² is nearly a combination of the
linear model's columns, so K2 trades off against the scale, the bias and the direction and its
estimate is noise with a huge variance; once s·f reaches −0.2·g, (s·f)² is even where s·f is
odd. :func:`fit_axis_3d` therefore refuses ``k2=True`` unless min(s·f) ≤ −0.2·g over the rows
(:data:`K2_MIN_NEGATIVE_G`; s from the linear solution, g the rows' median |f|).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from harness.core.errors import DesignError, IdentifiabilityError, InputError
from harness.core.fit import SCALE_RATIO_RANGE, scale_off_nominal_message
from harness.core.frames import span_of

FloatArray = npt.NDArray[np.float64]
CovarianceKind = Literal["residual", "absolute"]
COVARIANCE_KINDS: tuple[str, ...] = ("residual", "absolute")
#: Parameter order of every 4-vector and 4×4 covariance here.
NAMES: tuple[str, str, str, str] = ("w_x", "w_y", "w_z", "c")
#: Parameter order of the 5-vector and 5×5 covariance of the model with K2.
NAMES_K2: tuple[str, str, str, str, str] = (*NAMES, "k2")
#: Relative singular value below which the 4-column design counts as rank-deficient.
_RANK_RTOL = 1.0e-10
#: K2 is fitted only if the axis sees s·f ≤ −K2_MIN_NEGATIVE_G·g somewhere (module docstring).
K2_MIN_NEGATIVE_G = 0.2
#: Gauss–Newton of the K2 model: at most this many steps; it has converged when no step moves
#: a parameter by more than ``_GN_STEP_TOL`` of its standard deviation at one code of noise
#: (far below any real uncertainty, and above the rounding of a converged solution).
_GN_MAX_STEPS = 50
_GN_STEP_TOL = 1.0e-8


@dataclass(frozen=True)
class Uncertainty3D:
    """Standard uncertainties of an axis's derived numbers: k in (m/s²)/code, the scale error
    in ppm of k0, the bias in m/s², and the direction as an RMS angle in degrees."""

    k_mps2_per_code: float
    scale_error_ppm: float
    bias_mps2: float
    direction_deg: float

    def to_dict(self) -> dict[str, float]:
        return {"k_mps2_per_code": self.k_mps2_per_code, "scale_error_ppm": self.scale_error_ppm,
                "bias_mps2": self.bias_mps2, "direction_deg": self.direction_deg}


@dataclass(frozen=True)
class Fit3DResult:
    """One axis fitted in 3-D.

    ``w`` (3,) in codes per m/s² and ``c`` in codes; ``covariance`` (4×4, order :data:`NAMES`)
    of kind ``covariance_kind``; the derived ``k_mps2_per_code``, ``scale_error_ppm`` (against
    ``k0_mps2_per_code``), ``bias_mps2`` and unit ``direction`` (cube frame) with their
    uncertainties ``u`` and ``direction_covariance`` (3×3, rank 2); the Cramér–Rao bound
    ``crb_covariance``/``crb`` for the design at noise ``crb_noise_code_std`` (None: the rows'
    own ``code_std``); residuals in codes and their RMS in codes and m/s²; ``rank`` is that of
    the rows' gravity directions (always 3 in a result) and ``condition_number`` that of the
    column-scaled, whitened design (with K2: of its Jacobian at the solution). With K2 fitted,
    ``covariance`` and ``crb_covariance`` are the (w, c) blocks of the 5×5 matrices.
    """

    axis: str
    w: FloatArray
    c: float
    covariance: FloatArray
    covariance_kind: str
    k0_mps2_per_code: float
    k_mps2_per_code: float
    scale_error_ppm: float
    bias_mps2: float
    direction: FloatArray
    direction_covariance: FloatArray
    u: Uncertainty3D
    crb_covariance: FloatArray
    crb: Uncertainty3D
    crb_noise_code_std: float | None
    residuals_code: FloatArray
    residual_rms_code: float
    residual_rms_mps2: float
    n: int
    dof: int
    rank: int
    condition_number: float
    #: K2 in (m/s²)⁻¹ and its standard uncertainty and Cramér–Rao bound (None: not fitted), and
    #: the 5×5 covariance of (w, c, K2) (order :data:`NAMES_K2`, same kind as ``covariance``)
    k2_per_mps2: float | None = None
    k2_per_mps2_u: float | None = None
    k2_crb_per_mps2: float | None = None
    covariance_k2: FloatArray | None = None

    @property
    def direction_error_deg(self) -> float:
        """Alias of ``u.direction_deg``: the direction's standard uncertainty as an angle."""
        return self.u.direction_deg

    def angle_to_deg(self, direction: npt.ArrayLike) -> float:
        """Angle in degrees between the estimated direction and ``direction`` (any length)."""
        return angle_between_deg(self.direction, direction)

    def to_dict(self) -> dict[str, Any]:
        return {
            "axis": self.axis,
            "w_code_per_mps2": [float(v) for v in self.w], "c_code": self.c,
            "covariance": {"names": list(NAMES), "kind": self.covariance_kind,
                           "matrix": [[float(v) for v in row] for row in self.covariance]},
            "k_mps2_per_code": self.k_mps2_per_code, "scale_error_ppm": self.scale_error_ppm,
            "bias_mps2": self.bias_mps2, "direction": [float(v) for v in self.direction],
            "u": self.u.to_dict(), "crb": self.crb.to_dict(),
            "crb_noise_code_std": self.crb_noise_code_std,
            "residual_rms_code": self.residual_rms_code,
            "residual_rms_mps2": self.residual_rms_mps2, "n": self.n, "dof": self.dof,
            "rank": self.rank, "condition_number": self.condition_number,
            "k2_per_mps2": self.k2_per_mps2, "k2_per_mps2_u": self.k2_per_mps2_u,
            "k2_crb_per_mps2": self.k2_crb_per_mps2,
            "covariance_k2": None if self.covariance_k2 is None else {
                "names": list(NAMES_K2), "kind": self.covariance_kind,
                "matrix": [[float(v) for v in row] for row in self.covariance_k2]},
        }


def linear_parameters(direction: npt.ArrayLike, k_mps2_per_code: float,
                      bias_mps2: float) -> tuple[FloatArray, float]:
    """(w, c) of an axis from its direction (normalised), k ((m/s²)/code) and bias (m/s²)."""
    s = np.asarray(direction, dtype=np.float64).ravel()
    if s.size != 3 or not np.all(np.isfinite(s)) or not np.linalg.norm(s) > 0:
        raise InputError(f"direction: expected 3 finite numbers, not all zero, got {direction!r}")
    if not (math.isfinite(k_mps2_per_code) and k_mps2_per_code > 0):
        raise InputError(f"k {k_mps2_per_code!r}: expected a positive scale in (m/s²)/code")
    if not math.isfinite(bias_mps2):
        raise InputError(f"bias {bias_mps2!r}: expected a finite number in m/s²")
    s = s / np.linalg.norm(s)
    return np.asarray(s / k_mps2_per_code, dtype=np.float64), float(bias_mps2 / k_mps2_per_code)


def predict_codes_3d(w: npt.ArrayLike, c: float, f_mps2: npt.ArrayLike,
                     k2_per_mps2: float = 0.0) -> FloatArray:
    """Noise-free codes N = w·f + c + K2·(w·f)²/|w| at the specific forces f (n, 3) in m/s²,
    i.e. (s·f + K2·(s·f)² + b)/k with K2 in (m/s²)⁻¹ (0: the linear model)."""
    wv = np.asarray(w, dtype=np.float64)
    p = np.asarray(f_mps2, dtype=np.float64) @ wv
    if k2_per_mps2:
        p = p + k2_per_mps2 * p**2 / float(np.linalg.norm(wv))
    return np.asarray(p + c, dtype=np.float64)


def derived_uncertainty(w: npt.ArrayLike, c: float, covariance: npt.ArrayLike,
                        k0_mps2_per_code: float) -> tuple[Uncertainty3D, FloatArray]:
    """The uncertainties of k, the scale error, b and the direction from a 4×4 covariance of
    (w, c) (order :data:`NAMES`; w in codes per m/s², c in codes), and the 3×3 covariance of
    the unit direction (rank 2: its two tilts), by the first-order propagation of the
    module's docstring."""
    wv = np.asarray(w, dtype=np.float64).ravel()
    if wv.size != 3 or not np.all(np.isfinite(wv)) or not np.linalg.norm(wv) > 0:
        raise InputError(f"w: expected 3 finite numbers, not all zero, got {w!r}")
    cov = np.asarray(covariance, dtype=np.float64)
    if cov.shape != (4, 4) or not np.all(np.isfinite(cov)):
        raise InputError(f"covariance: expected a finite 4×4 matrix, got shape {cov.shape}")
    return _propagate(wv, float(c), cov, _required_positive("k0", k0_mps2_per_code))


def angle_between_deg(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    """Angle in degrees between two nonzero vectors (atan2 form: accurate near 0)."""
    u = np.asarray(a, dtype=np.float64)
    v = np.asarray(b, dtype=np.float64)
    return math.degrees(math.atan2(float(np.linalg.norm(np.cross(u, v))), float(u @ v)))


# ---------------------------------------------------------------------------------------------
# Inputs


def _rows(f_mps2: npt.ArrayLike, code: npt.ArrayLike, code_std: npt.ArrayLike | None,
          axis: str) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    try:
        f = np.asarray(f_mps2, dtype=np.float64)
        y = np.asarray(code, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"axis {axis}: f_mps2 and code must be numbers") from None
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"axis {axis}: f_mps2: expected shape (n, 3), got {f.shape}")
    if y.shape != (f.shape[0],):
        raise InputError(f"axis {axis}: code: expected {f.shape[0]} values (one per row), got "
                         f"shape {y.shape}")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(y))):
        raise InputError(f"axis {axis}: f_mps2 and code must be finite")
    if f.shape[0] < 5:
        raise InputError(f"axis {axis}: need at least 5 rows for 4 unknowns and a residual, got "
                         f"{f.shape[0]}")
    std = None
    if code_std is not None:
        std = np.asarray(code_std, dtype=np.float64)
        if std.ndim == 0:
            std = np.full(y.size, float(std))
        if std.shape != y.shape or not np.all(np.isfinite(std)) or not np.all(std > 0):
            raise InputError(f"axis {axis}: code_std: expected one positive finite standard "
                             "deviation (codes) per row")
    return f, y, std


def _positive(name: str, value: float | None) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not (math.isfinite(value) and value > 0):
        raise InputError(f"{name} {value!r}: expected a positive finite number")
    return float(value)


def _required_positive(name: str, value: float | None) -> float:
    checked = _positive(name, value)
    if checked is None:
        raise InputError(f"{name}: missing")
    return checked


def _check_span(f: FloatArray, axis: str) -> int:
    span = span_of(f)
    if span.rank < 3:
        unknown = "; ".join("(" + ", ".join(f"{c:.6g}" for c in d) + ")"
                            for d in span.unidentified)
        raise IdentifiabilityError(
            f"axis {axis}: the rows' gravity directions span {span.rank} dimension(s), so the "
            f"sensitivity along {unknown} (cube frame) is not identified: add a mounting that "
            "turns the cube (e.g. tilt-x or tilt-y)")
    return span.rank


# ---------------------------------------------------------------------------------------------
# Linear algebra


def _svd_solve(xw: FloatArray, yw: FloatArray, axis: str
               ) -> tuple[FloatArray, FloatArray, float]:
    """β, (XwᵀXw)⁻¹ and the condition number, from the SVD of the column-scaled design."""
    scale = np.max(np.abs(xw), axis=0)
    if np.any(scale == 0):
        raise DesignError(f"axis {axis}: design column {NAMES_K2[int(np.argmin(scale))]} is "
                          "identically zero")
    u, sv, vt = np.linalg.svd(xw / scale, full_matrices=False)
    if not sv[-1] > _RANK_RTOL * sv[0] and xw.shape[1] == 5:
        raise DesignError(f"axis {axis}: the design cannot separate K2 from the linear terms "
                          "(rank < 5): add angles that point the axis down")
    if not sv[-1] > _RANK_RTOL * sv[0]:
        # the directions span space, yet a combination of w and c is constant over the rows
        # (e.g. every up vector on one small circle): the bias is confounded with w
        raise DesignError(f"axis {axis}: the design cannot separate the bias from the "
                          "sensitivity (rank < 4): use more table angles per mounting")
    beta = (vt.T @ ((u.T @ yw) / sv)) / scale
    inv = ((vt.T / sv**2) @ vt) / np.outer(scale, scale)
    return (np.asarray(beta, dtype=np.float64), np.asarray(inv, dtype=np.float64),
            float(sv[0] / sv[-1]))


def _propagate(w: FloatArray, c: float, cov: FloatArray, k0: float
               ) -> tuple[Uncertainty3D, FloatArray]:
    r = float(np.linalg.norm(w))
    s = w / r
    jk = np.concatenate([-w / r**3, [0.0]])
    jb = np.concatenate([-c * w / r**3, [1.0 / r]])
    js = np.zeros((3, 4))
    js[:, :3] = (np.eye(3) - np.outer(s, s)) / r
    var_k = float(jk @ cov @ jk)
    cov_s = js @ cov @ js.T
    u_k = math.sqrt(max(var_k, 0.0))
    return (Uncertainty3D(
        k_mps2_per_code=u_k, scale_error_ppm=u_k / k0 * 1e6,
        bias_mps2=math.sqrt(max(float(jb @ cov @ jb), 0.0)),
        direction_deg=math.degrees(math.sqrt(max(float(np.trace(cov_s)), 0.0))),
    ), np.asarray(cov_s, dtype=np.float64))


# ---------------------------------------------------------------------------------------------
# Public entry points


def fit_axis_3d(
    f_mps2: npt.ArrayLike,
    code: npt.ArrayLike,
    *,
    k0_mps2_per_code: float,
    code_std: npt.ArrayLike | None = None,
    noise_code_std: float | None = None,
    covariance: str = "residual",
    axis: str = "axis",
    k2: bool = False,
) -> Fit3DResult:
    """Fit (w, c) of one axis to rows (f_j in m/s², N_j in codes) of any mountings.

    ``code_std`` (codes, scalar or per row) weights the rows; ``noise_code_std`` (codes) is the
    white noise the Cramér–Rao bound is computed for (and the absolute covariance's, when no
    ``code_std`` is given). ``k2=True`` fits the second-order term K2 as well (the module's
    docstring). Raises IdentifiabilityError when the rows' gravity directions span less than
    3-D, or, with ``k2``, when the axis never sees −0.2·g (see the module's docstring),
    DesignError when the bias is confounded, and InputError when the fitted k is outside
    :data:`harness.core.fit.SCALE_RATIO_RANGE` × k0.
    """
    k0 = _required_positive("k0", k0_mps2_per_code)
    if covariance not in COVARIANCE_KINDS:
        raise InputError(f"covariance {covariance!r}: expected one of "
                         f"{', '.join(COVARIANCE_KINDS)}")
    if not isinstance(k2, bool):
        raise InputError(f"k2 {k2!r}: expected True or False")
    noise = _positive("noise_code_std", noise_code_std)
    f, y, std = _rows(f_mps2, code, code_std, axis)
    if covariance == "absolute" and std is None and noise is None:
        raise InputError("covariance 'absolute' needs code_std or noise_code_std: the noise it "
                         "trusts")
    rank = _check_span(f, axis)
    x = np.column_stack([f, np.ones(f.shape[0])])
    sw = np.ones(y.size) if std is None else 1.0 / std
    beta, inv, cond = _svd_solve(x * sw[:, None], y * sw, axis)
    design = x
    if k2:
        _check_k2_reach(f, beta[:3], axis)
        beta, design, inv, cond = _gauss_newton_k2(f, y, sw, beta, axis)
    n_par = beta.size
    resid = y - _model(f, beta)
    dof = y.size - n_par
    if dof < 1:
        raise InputError(f"axis {axis}: need at least {n_par + 1} rows for {n_par} unknowns and "
                         f"a residual, got {y.size}")
    s2 = float(np.sum((resid * sw) ** 2)) / dof
    if noise is not None:
        # the stated white noise on every row: the unweighted design's information
        inv_plain = inv if std is None else _svd_solve(design, y, axis)[1]
        crb_full = noise**2 * inv_plain
    elif std is not None:
        crb_full = inv  # the rows were whitened by their own standard deviations
    else:
        crb_full = s2 * inv  # no stated noise: the residuals' level
    # absolute: the whitened rows have unit variance, or every row has σ = noise
    absolute = inv if std is not None else crb_full
    cov_full = s2 * inv if covariance == "residual" else absolute
    cov = cov_full[:4, :4]
    crb_cov = crb_full[:4, :4]
    w = beta[:3].copy()
    c = float(beta[3])
    r = float(np.linalg.norm(w))
    k = 1.0 / r if r > 0 else math.inf
    if not SCALE_RATIO_RANGE[0] <= k / k0 <= SCALE_RATIO_RANGE[1]:
        # the same refusal as the in-plane fit: a wrong k0 or a channel without gravity signal
        raise InputError(f"axis {axis}: {scale_off_nominal_message(k / k0)}")
    u, cov_s = _propagate(w, c, cov, k0)
    crb, _ = _propagate(w, c, crb_cov, k0)
    rms_code = float(math.sqrt(np.mean(resid**2)))
    return Fit3DResult(
        axis=axis, w=w, c=c, covariance=np.asarray(cov, dtype=np.float64),
        covariance_kind=covariance, k0_mps2_per_code=k0, k_mps2_per_code=k,
        scale_error_ppm=(k / k0 - 1.0) * 1e6, bias_mps2=c * k, direction=w / r,
        direction_covariance=cov_s, u=u, crb_covariance=np.asarray(crb_cov, dtype=np.float64),
        crb=crb, crb_noise_code_std=noise if noise is not None else (
            None if std is not None else math.sqrt(s2)),
        residuals_code=resid, residual_rms_code=rms_code, residual_rms_mps2=k * rms_code,
        n=int(y.size), dof=dof, rank=rank, condition_number=cond,
        k2_per_mps2=float(beta[4]) if k2 else None,
        k2_per_mps2_u=math.sqrt(max(float(cov_full[4, 4]), 0.0)) if k2 else None,
        k2_crb_per_mps2=math.sqrt(max(float(crb_full[4, 4]), 0.0)) if k2 else None,
        covariance_k2=np.asarray(cov_full, dtype=np.float64) if k2 else None,
    )


def _model(f: FloatArray, beta: FloatArray) -> FloatArray:
    """Codes of the linear (4 parameters) or K2 (5) model at the rows f."""
    return predict_codes_3d(beta[:3], float(beta[3]), f,
                            float(beta[4]) if beta.size == 5 else 0.0)


def _check_k2_reach(f: FloatArray, w: FloatArray, axis: str) -> None:
    """IdentifiabilityError unless the axis (direction of the linear solution) sees
    s·f ≤ −K2_MIN_NEGATIVE_G·g on some row (g: the rows' median |f|, gravity at rest)."""
    g = float(np.median(np.linalg.norm(f, axis=1)))
    lowest = float(np.min(f @ (w / np.linalg.norm(w))))
    if lowest > -K2_MIN_NEGATIVE_G * g:
        raise IdentifiabilityError(
            f"axis {axis}: K2 is not identified: the rows reach s·f = {lowest / g:+.3f} g at the "
            f"lowest, and without accelerations down to −{K2_MIN_NEGATIVE_G:g} g (s·f)² is "
            "nearly a combination of the linear terms, so K2 trades off against scale, bias and "
            "direction; add a mounting or angles that point the axis down")


def _k2_jacobian(f: FloatArray, beta: FloatArray) -> FloatArray:
    """∂N/∂(w, c, K2) of N = w·f + c + K2·(w·f)²/|w| at β (n × 5)."""
    w, k2 = beta[:3], float(beta[4])
    r = float(np.linalg.norm(w))
    p = f @ w
    dw = f + k2 * (2.0 * p[:, None] * f / r - (p**2)[:, None] * w[None, :] / r**3)
    return np.column_stack([dw, np.ones(f.shape[0]), p**2 / r])


def _gauss_newton_k2(f: FloatArray, y: FloatArray, sw: FloatArray, beta_lin: FloatArray,
                     axis: str) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """Gauss–Newton of the K2 model from the linear solution: (β, Jacobian at β,
    (JwᵀJw)⁻¹ of the whitened Jacobian, its condition number)."""
    beta = np.append(beta_lin, 0.0)
    for _ in range(_GN_MAX_STEPS):
        jac = _k2_jacobian(f, beta)
        step, inv, _ = _svd_solve(jac * sw[:, None], (y - _model(f, beta)) * sw, axis)
        beta = beta + step
        if np.all(np.abs(step) <= _GN_STEP_TOL * np.sqrt(np.diag(inv))):
            break
    else:
        raise DesignError(f"axis {axis}: the fit with K2 did not converge in {_GN_MAX_STEPS} "
                          "Gauss–Newton steps")
    jac = _k2_jacobian(f, beta)
    _, inv, cond = _svd_solve(jac * sw[:, None], np.zeros(y.size), axis)
    return beta, jac, inv, cond


def fit_axes_3d(
    names: Sequence[str],
    f_mps2: npt.ArrayLike,
    codes: npt.ArrayLike,
    *,
    k0_mps2_per_code: float | Sequence[float],
    code_std: npt.ArrayLike | None = None,
    noise_code_std: float | Sequence[float] | None = None,
    covariance: str = "residual",
    k2: bool = False,
) -> tuple[Fit3DResult, ...]:
    """:func:`fit_axis_3d` for every column of ``codes`` (n × m, codes) over the same rows f;
    k0, ``code_std`` (n × m or per row) and ``noise_code_std`` may be per axis."""
    y = np.asarray(codes, dtype=np.float64)
    if y.ndim != 2 or y.shape[1] != len(names):
        raise InputError(f"codes: expected shape (n, {len(names)}), got {y.shape}")
    m = len(names)
    k0s = [_required_positive("k0", k) for k in _per_axis("k0", k0_mps2_per_code, m)]
    noises = _per_axis("noise_code_std", noise_code_std, m)
    std = None if code_std is None else np.asarray(code_std, dtype=np.float64)
    if std is not None and std.ndim == 1:
        std = np.repeat(std[:, None], m, axis=1)
    return tuple(
        fit_axis_3d(f_mps2, y[:, i], k0_mps2_per_code=k0s[i],
                    code_std=None if std is None else std[:, i], noise_code_std=noises[i],
                    covariance=covariance, axis=names[i], k2=k2)
        for i in range(m))


def _per_axis(name: str, value: float | Sequence[float] | None, m: int) -> list[float | None]:
    if value is None or isinstance(value, (int, float)):
        return [value] * m
    values: list[float | None] = list(value)
    if len(values) != m:
        raise InputError(f"{name}: expected one value or {m} (one per axis), got {len(values)}")
    return values


def design_crb_3d(f_mps2: npt.ArrayLike, *, w: npt.ArrayLike, c: float, noise_code_std: float,
                  k0_mps2_per_code: float) -> tuple[FloatArray, Uncertainty3D]:
    """The Cramér–Rao bound of (w, c) (4×4) and of the derived numbers for a design f (n, 3,
    m/s²), an axis (w, c) and white noise of ``noise_code_std`` codes per row, without data."""
    noise = _required_positive("noise_code_std", noise_code_std)
    k0 = _required_positive("k0", k0_mps2_per_code)
    f, _, _ = _rows(f_mps2, np.zeros(np.shape(f_mps2)[0]), None, "design")
    _check_span(f, "design")
    x = np.column_stack([f, np.ones(f.shape[0])])
    _, inv, _ = _svd_solve(x, np.zeros(f.shape[0]), "design")
    cov = noise**2 * inv
    wv = np.asarray(w, dtype=np.float64)
    u, _ = _propagate(wv, float(c), cov, k0)
    return cov, u
