"""Vectorized exact fits of many sweeps at once (the batch form of ``fit(method="exact")``).

Each sweep is one axis, one mounting, fitted with the exact linear reparametrisation of
docs/design.md decision 1: least squares on [sin θ, cos θ, 1] with θ = α + φ, then k = g/√(A²+B²),
Δα = atan2(B, A), δa = C·k, and the covariance of (δa, k, Δα) propagated through the analytic
Jacobian of that map and scaled by the residual variance. The numbers agree with
:func:`harness.core.fit.fit` to rounding (relative differences of order ε·κ², κ the design's
condition number — about 1e-13 for the paper's 0–90° sweep).

Two layouts are vectorized differently:

- a shared design (one angle vector, optionally one weight vector for all sweeps): the weighted
  pseudo-inverse and the information matrix are computed once, and every sweep costs two small
  matrix products;
- per-sweep angles or per-sweep weights: batched 3×3 normal equations solved with
  ``np.linalg.solve``. Their condition numbers come from the column-scaled information matrix;
  a sweep whose estimate exceeds :data:`GRAM_CONDITION_LIMIT` (where squaring κ would cost
  digits) is re-examined by an SVD of its design, which also decides rank deficiency exactly as
  the single-sweep fit does.

Reversal mountings, K2 and drift terms are not batched: use :func:`harness.core.fit.fit` for those.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from harness.core.errors import DesignError, InputError
from harness.core.fit import (
    _RANK_RTOL,
    SCALE_RATIO_RANGE,
    _arc_deg,
    _check_rank,
    scale_off_nominal_message,
)
from harness.core.model import STANDARD_GRAVITY_MPS2, _check_g

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Sweeps processed per block; keeps temporaries (a few blocks × positions × 8 bytes) in cache.
CHUNK_SWEEPS = 8192
#: Above this condition-number estimate from the 3×3 information matrix, the estimate (whose
#: relative error grows like ε·κ²) is replaced by an SVD of the sweep's design matrix.
GRAM_CONDITION_LIMIT = 1.0e3
#: Parameters in the order of :attr:`BatchFitResult.covariance`.
NAMES: tuple[str, str, str] = ("bias_mps2", "scale_mps2_per_code", "misalignment_deg")
_N_PARAMS = 3
_DEG_PER_RAD = 180.0 / math.pi


@dataclass(frozen=True)
class BatchFitResult:
    """Exact fits of a batch of sweeps; every array has the batch shape ``(...)``.

    Units: ``bias_mps2`` m/s², ``scale_mps2_per_code`` (m/s²)/code, ``scale_error_ppm`` parts per
    million of k0, ``misalignment_deg`` degrees, ``residual_rms_mps2`` m/s²; each ``<name>_u`` is
    the standard uncertainty in the same unit. ``n`` is the number of positions per sweep and
    ``condition_number`` that of the column-scaled (weighted) design; both may be read-only
    broadcast views when they are shared by every sweep. ``covariance`` has shape ``(..., 3, 3)``
    in the order of :data:`NAMES` (bias, scale, misalignment in degrees). All arrays are
    read-only.
    """

    bias_mps2: FloatArray
    bias_mps2_u: FloatArray
    scale_mps2_per_code: FloatArray
    scale_mps2_per_code_u: FloatArray
    scale_error_ppm: FloatArray
    scale_error_ppm_u: FloatArray
    misalignment_deg: FloatArray
    misalignment_deg_u: FloatArray
    residual_rms_mps2: FloatArray
    n: IntArray
    condition_number: FloatArray
    covariance: FloatArray

    names: ClassVar[tuple[str, str, str]] = NAMES
    #: Keys of :meth:`item`, in the order of :meth:`harness.core.fit.FitResult.parameters`.
    KEYS: ClassVar[tuple[str, ...]] = (
        "bias_mps2", "bias_mps2_u", "scale_mps2_per_code", "scale_mps2_per_code_u",
        "scale_error_ppm", "scale_error_ppm_u", "misalignment_deg", "misalignment_deg_u",
        "residual_rms_mps2", "n", "condition_number",
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            arr = getattr(self, f.name)
            if arr.flags.writeable:
                arr.setflags(write=False)

    @property
    def shape(self) -> tuple[int, ...]:
        """The batch shape: ``code.shape[:-1]`` of the call."""
        return tuple(self.bias_mps2.shape)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def size(self) -> int:
        """Number of sweeps in the batch."""
        return int(self.bias_mps2.size)

    def __len__(self) -> int:
        if not self.shape:
            raise TypeError("len() of a BatchFitResult for a single sweep (shape ())")
        return self.shape[0]

    def item(self, index: int | Sequence[int] = ()) -> dict[str, float]:
        """The docs/design.md-named numbers of one sweep, like :meth:`FitResult.parameters`.

        ``index`` selects one sweep: an int for a one-dimensional batch, a tuple of ints
        otherwise (``()`` for a single-sweep result). ``n`` is returned as an int.
        """
        key = (index,) if isinstance(index, int | np.integer) else tuple(index)
        if len(key) != self.ndim:
            raise IndexError(f"index {index!r}: expected {self.ndim} integer(s) for batch shape "
                             f"{self.shape}")
        out: dict[str, float] = {}
        for name in self.KEYS:
            value = getattr(self, name)[key]
            out[name] = int(value) if name == "n" else float(value)
        return out


# ---------------------------------------------------------------------------------------------
# Validation


def _as_float_array(name: str, value: npt.ArrayLike) -> FloatArray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected numbers") from None


def _format_index(index: tuple[int, ...]) -> str:
    return "[" + ", ".join(str(i) for i in index) + "]"


def _check_finite(name: str, arr: FloatArray) -> None:
    """InputError naming the first non-finite element of ``arr`` (C order)."""
    # One reduction finds out whether there is anything to report, without a boolean temporary
    # as large as the data; a sum can only be non-finite if an element is (or on overflow, in
    # which case the search below finds nothing and the values are legal).
    with np.errstate(over="ignore", invalid="ignore"):
        total = np.sum(arr)
    if np.isfinite(total):
        return
    bad = np.flatnonzero(~np.isfinite(arr.ravel()))
    if bad.size:
        idx = tuple(int(i) for i in np.unravel_index(int(bad[0]), arr.shape))
        raise InputError(f"{name}{_format_index(idx)} is {arr[idx]!r}, expected a finite number")


def _check_broadcast(name: str, arr: FloatArray, shape: tuple[int, ...]) -> None:
    if arr.ndim == 0:
        return
    try:
        ok = np.broadcast_shapes(arr.shape, shape) == shape
    except ValueError:
        ok = False
    if not ok or (name == "angle_deg" and arr.shape[-1] != shape[-1]):
        raise InputError(f"{name}: shape {arr.shape} does not match code's shape {shape} "
                         f"(expected ({shape[-1]},) or a shape that broadcasts to {shape})")


def _is_shared(arr: FloatArray) -> bool:
    """True when every sweep sees the same vector (no leading axis longer than one)."""
    return all(d == 1 for d in arr.shape[:-1])


def _shared_vector(arr: FloatArray, p: int) -> FloatArray:
    """The one length-``p`` vector of an array that :func:`_is_shared` accepted."""
    return np.broadcast_to(arr, (*arr.shape[:-1], p) if arr.ndim else (p,)).reshape(p)


def _sweep_index(flat: int, lead: tuple[int, ...]) -> str:
    return _format_index(tuple(int(i) for i in np.unravel_index(flat, lead))) if lead else "[]"


# ---------------------------------------------------------------------------------------------
# Public entry point


def fit_batch(
    angle_deg: npt.ArrayLike,
    code: npt.ArrayLike,
    *,
    k0_mps2_per_code: float,
    g_mps2: float = STANDARD_GRAVITY_MPS2,
    phase_deg: npt.ArrayLike = 0.0,
    code_std: npt.ArrayLike | None = None,
) -> BatchFitResult:
    """Fit every sweep of ``code`` (shape ``(..., P)``, ADC codes) with the exact method.

    ``angle_deg`` (table angles, degrees) has shape ``(P,)`` for angles shared by all sweeps or
    ``(..., P)`` (anything that broadcasts to ``code``) for per-sweep angles; ``phase_deg``
    (the axis's nominal phase φ, degrees) and ``code_std`` (standard deviation of each mean code,
    codes; rows are weighted by 1/code_std²) broadcast the same way. ``k0_mps2_per_code`` is the
    nominal scale in (m/s²)/code and ``g_mps2`` the local gravity in m/s².

    Raises InputError for non-finite or mis-shaped inputs (naming the argument and the first bad
    element) and DesignError when a design cannot identify the three parameters (naming the
    first bad sweep when sweeps have their own designs). The result has batch shape
    ``code.shape[:-1]``.
    """
    if not (math.isfinite(k0_mps2_per_code) and k0_mps2_per_code > 0):
        raise InputError(f"k0 {k0_mps2_per_code!r}: expected a positive finite number")
    _check_g(g_mps2)
    angle = _as_float_array("angle_deg", angle_deg)
    codes = _as_float_array("code", code)
    phase = _as_float_array("phase_deg", phase_deg)
    std = None if code_std is None else _as_float_array("code_std", code_std)
    if codes.ndim == 0:
        raise InputError("code: expected an array of shape (..., positions), got a scalar")
    if angle.ndim == 0:
        raise InputError("angle_deg: expected an array of shape (positions,) or (..., positions)")
    shape = tuple(codes.shape)
    for name, arr in (("angle_deg", angle), ("phase_deg", phase), ("code_std", std)):
        if arr is not None:
            _check_broadcast(name, arr, shape)
    for name, arr in (("angle_deg", angle), ("code", codes), ("phase_deg", phase),
                      ("code_std", std)):
        if arr is not None:
            _check_finite(name, arr)
    if std is not None and np.any(std <= 0):
        idx = tuple(int(i) for i in np.argwhere(std <= 0)[0]) if std.ndim else ()
        raise InputError(f"code_std{_format_index(idx)} is {std[idx]!r}, expected a positive "
                         "number")
    p = shape[-1]
    if p <= _N_PARAMS:
        raise DesignError(f"design has {p} rows for {_N_PARAMS} parameters: too few")

    lead = shape[:-1]
    # same operation order as fit(), so θ is bit-identical; a zero phase needs no copy
    theta_deg = angle if (phase.ndim == 0 and phase == 0.0) else angle + phase
    flat_code = codes.reshape(-1, p)
    shared_angles = _is_shared(theta_deg)
    shared_weights = std is None or _is_shared(std)
    theta_flat = (_shared_vector(theta_deg, p) if shared_angles
                  else np.broadcast_to(theta_deg, shape).reshape(-1, p))
    if std is None:
        std_flat: FloatArray | None = None
    else:
        std_flat = (_shared_vector(std, p) if shared_weights
                    else np.broadcast_to(std, shape).reshape(-1, p))

    out = _Outputs(flat_code.shape[0])
    g = float(g_mps2)
    if shared_angles and shared_weights:
        weights = None if std_flat is None else 1.0 / std_flat**2
        condition = _fit_shared(np.radians(theta_flat), weights, flat_code, g, out, lead)
        cond_arr: FloatArray = np.broadcast_to(np.float64(condition), lead)
    else:
        _fit_per_sweep(theta_flat, std_flat, flat_code, g, out, lead)
        cond_arr = out.condition.reshape(lead)
    result = out.result(lead, p, float(k0_mps2_per_code), cond_arr)
    ratio = np.asarray(result.scale_mps2_per_code) / k0_mps2_per_code
    off = (ratio < SCALE_RATIO_RANGE[0]) | (ratio > SCALE_RATIO_RANGE[1])
    if off.any():
        first = np.unravel_index(int(np.flatnonzero(off.ravel())[0]), off.shape)
        raise InputError(f"code: sweep {list(map(int, first))}: "
                         f"{scale_off_nominal_message(float(ratio[first]))}")
    return result


# ---------------------------------------------------------------------------------------------
# Outputs and the map from LS coefficients to physical parameters


class _Outputs:
    """Preallocated flat outputs that the chunks fill in."""

    def __init__(self, count: int) -> None:
        self.values = np.empty((count, _N_PARAMS))
        self.covariance = np.empty((count, _N_PARAMS, _N_PARAMS))
        self.residual_rms = np.empty(count)
        self.condition = np.empty(count)

    def result(self, lead: tuple[int, ...], p: int, k0: float,
               condition: FloatArray) -> BatchFitResult:
        # contiguous columns, so that a caller's array does not pin the whole (m, 3) block
        vals = np.ascontiguousarray(self.values.T)
        var = np.ascontiguousarray(np.diagonal(self.covariance, axis1=1, axis2=2).T)
        u = np.sqrt(np.maximum(var, 0.0))
        k = vals[1]
        return BatchFitResult(
            bias_mps2=vals[0].reshape(lead),
            bias_mps2_u=u[0].reshape(lead),
            scale_mps2_per_code=k.reshape(lead),
            scale_mps2_per_code_u=u[1].reshape(lead),
            scale_error_ppm=((k / k0 - 1.0) * 1e6).reshape(lead),
            scale_error_ppm_u=(u[1] / k0 * 1e6).reshape(lead),
            misalignment_deg=vals[2].reshape(lead),
            misalignment_deg_u=u[2].reshape(lead),
            residual_rms_mps2=self.residual_rms.reshape(lead),
            n=np.broadcast_to(np.int64(p), lead),
            condition_number=condition,
            covariance=self.covariance.reshape((*lead, _N_PARAMS, _N_PARAMS)),
        )


def _physical(beta: FloatArray, ss_weighted: FloatArray, ss: FloatArray, info_inv: FloatArray,
              g: float, p: int, out: _Outputs, rows: slice, lead: tuple[int, ...]) -> None:
    """Map LS coefficients (A, B, C) of a chunk to (δa, k, Δα), their covariance and rms.

    ``info_inv`` is (3, 3) for a shared design or (m, 3, 3); ``ss_weighted`` and ``ss`` are the
    weighted and plain residual sums of squares in codes².
    """
    a, b, c = beta[:, 0], beta[:, 1], beta[:, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r2 = a * a + b * b
        r = np.sqrt(r2)
        k = g / r
        r3 = r2 * r
        dk_da = -g * a / r3
        dk_db = -g * b / r3
        jac = np.zeros((beta.shape[0], _N_PARAMS, _N_PARAMS))
        jac[:, 0, 0] = c * dk_da
        jac[:, 0, 1] = c * dk_db
        jac[:, 0, 2] = k
        jac[:, 1, 0] = dk_da
        jac[:, 1, 1] = dk_db
        jac[:, 2, 0] = -b / r2 * _DEG_PER_RAD
        jac[:, 2, 1] = a / r2 * _DEG_PER_RAD
        s2 = ss_weighted / (p - _N_PARAMS)
        cov = (jac @ info_inv) @ jac.transpose(0, 2, 1)
        cov *= s2[:, None, None]
        vals = out.values[rows]
        vals[:, 0] = c * k
        vals[:, 1] = k
        vals[:, 2] = np.degrees(np.arctan2(b, a))
        rms = k * np.sqrt(ss / p)
    finite = np.isfinite(vals).all(axis=1) & np.isfinite(cov).all(axis=(1, 2)) & np.isfinite(rms)
    if not finite.all():
        first = int(np.flatnonzero(~finite)[0])
        where = _sweep_index(rows.start + first, lead)
        why = ("no sin/cos (gravity) component, so the scale factor is undefined; is the "
               "channel dead or constant?" if r2[first] == 0
               else "the fit is not finite: codes or code_std out of floating-point range")
        raise InputError(f"code: sweep {where}: {why}")
    out.covariance[rows] = cov
    out.residual_rms[rows] = rms


def _chunks(count: int) -> list[slice]:
    return [slice(i, min(i + CHUNK_SWEEPS, count)) for i in range(0, count, CHUNK_SWEEPS)]


# ---------------------------------------------------------------------------------------------
# One design for every sweep


def _fit_shared(theta: FloatArray, weights: FloatArray | None, code: FloatArray, g: float,
                out: _Outputs, lead: tuple[int, ...]) -> float:
    """Fit all rows of ``code`` (m, P) against one design; returns its condition number."""
    p = theta.shape[0]
    _, distinct = _arc_deg(np.degrees(theta))
    if distinct < 3:
        raise DesignError(f"design has {distinct} distinct angle(s): at least 3 are needed")
    x = np.column_stack([np.sin(theta), np.cos(theta), np.ones(p)])
    sw = np.ones(p) if weights is None else np.sqrt(weights)
    xw = x * sw[:, None]
    condition = _check_rank(xw, ["sin", "cos", "offset"])
    info_inv = np.linalg.inv(xw.T @ xw)
    # β = pinv(Xw)·(√w·y): folding √w into the pseudo-inverse saves weighting every sweep.
    solve_t = np.ascontiguousarray((np.linalg.pinv(xw) * sw).T)  # (P, 3)
    x_t = np.ascontiguousarray(x.T)
    for rows in _chunks(code.shape[0]):
        y = code[rows]
        beta = y @ solve_t
        resid = y - beta @ x_t
        ss = np.einsum("ij,ij->i", resid, resid)
        ss_w = ss if weights is None else np.einsum("ij,ij,j->i", resid, resid, weights)
        _physical(beta, ss_w, ss, info_inv, g, p, out, rows, lead)
    return condition


# ---------------------------------------------------------------------------------------------
# A design per sweep


def _fit_per_sweep(theta_deg: FloatArray, std: FloatArray | None, code: FloatArray, g: float,
                   out: _Outputs, lead: tuple[int, ...]) -> None:
    """Fit rows of ``code`` (m, P) whose angles or weights differ per sweep.

    ``theta_deg`` (α + φ, degrees) is (P,) or (m, P); ``std`` (codes) is None, (P,) or (m, P).
    Radians and weights are formed chunk by chunk so that no full-size temporary is needed.
    """
    m, p = code.shape
    shared_theta = theta_deg.ndim == 1
    if shared_theta:
        theta_all = np.radians(theta_deg)
        # the geometry is common, so a too-small angle set fails every sweep alike
        _, distinct = _arc_deg(np.degrees(theta_all))
        if distinct < 3:
            raise DesignError(f"design has {distinct} distinct angle(s): at least 3 are needed")
        s_all, c_all = np.sin(theta_all), np.cos(theta_all)
    w_all = None if std is None or std.ndim == 2 else 1.0 / std**2
    for rows in _chunks(m):
        y = code[rows]
        n_rows = y.shape[0]
        if shared_theta:
            th = np.broadcast_to(theta_all, y.shape)
            s = np.broadcast_to(s_all, y.shape)
            c = np.broadcast_to(c_all, y.shape)
        else:
            th = np.radians(theta_deg[rows])
            s, c = np.sin(th), np.cos(th)
        if std is None:
            w = None
        elif w_all is not None:
            w = np.broadcast_to(w_all, y.shape)
        else:
            w = 1.0 / std[rows] ** 2
        gram, rhs, scale = _normal_equations(s, c, w, y)
        condition, flagged = _gram_condition(gram, scale)
        beta = np.empty((n_rows, _N_PARAMS))
        info_inv = np.empty((n_rows, _N_PARAMS, _N_PARAMS))
        good = ~flagged
        if flagged.any():
            idx = np.flatnonzero(flagged)
            condition[idx], beta[idx], info_inv[idx] = _svd_fallback(
                th[idx], s[idx], c[idx], None if w is None else w[idx], y[idx], scale[idx],
                rows.start + idx, lead)
        if good.all():
            beta[:], info_inv[:] = _solve_with_inverse(gram, rhs)
        elif good.any():
            beta[good], info_inv[good] = _solve_with_inverse(gram[good], rhs[good])
        resid = s * beta[:, 0:1]
        resid += c * beta[:, 1:2]
        resid += beta[:, 2:3]
        np.subtract(y, resid, out=resid)
        ss = np.einsum("ij,ij->i", resid, resid)
        ss_w = ss if w is None else np.einsum("ij,ij,ij->i", resid, resid, w)
        out.condition[rows] = condition
        _physical(beta, ss_w, ss, info_inv, g, p, out, rows, lead)


def _solve_with_inverse(gram: FloatArray, rhs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """β and (XᵀWX)⁻¹ from one batched LU solve of [rhs | I]."""
    eye = np.broadcast_to(np.eye(_N_PARAMS), gram.shape)
    sol = np.linalg.solve(gram, np.concatenate([rhs[:, :, None], eye], axis=2))
    return sol[:, :, 0], sol[:, :, 1:]


def _normal_equations(s: FloatArray, c: FloatArray, w: FloatArray | None, y: FloatArray
                      ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per-sweep XᵀWX (m, 3, 3), XᵀWy (m, 3) and the column scales max|√w·X| (m, 3)."""
    n_rows, p = y.shape
    gram = np.empty((n_rows, _N_PARAMS, _N_PARAMS))
    rhs = np.empty((n_rows, _N_PARAMS))
    scale = np.empty((n_rows, _N_PARAMS))
    if w is None:
        ws, wc = s, c
        gram[:, 2, 2] = p
        rhs[:, 2] = y.sum(axis=1)
        scale[:, 0] = np.abs(s).max(axis=1)
        scale[:, 1] = np.abs(c).max(axis=1)
        scale[:, 2] = 1.0
    else:
        ws, wc = w * s, w * c
        gram[:, 2, 2] = w.sum(axis=1)
        rhs[:, 2] = np.einsum("ij,ij->i", w, y)
        sw = np.sqrt(w)
        scale[:, 0] = np.abs(sw * s).max(axis=1)
        scale[:, 1] = np.abs(sw * c).max(axis=1)
        scale[:, 2] = sw.max(axis=1)
    gram[:, 0, 0] = np.einsum("ij,ij->i", ws, s)
    gram[:, 0, 1] = gram[:, 1, 0] = np.einsum("ij,ij->i", ws, c)
    gram[:, 0, 2] = gram[:, 2, 0] = ws.sum(axis=1)
    gram[:, 1, 1] = np.einsum("ij,ij->i", wc, c)
    gram[:, 1, 2] = gram[:, 2, 1] = wc.sum(axis=1)
    rhs[:, 0] = np.einsum("ij,ij->i", ws, y)
    rhs[:, 1] = np.einsum("ij,ij->i", wc, y)
    return gram, rhs, scale


def _gram_condition(gram: FloatArray, scale: FloatArray
                    ) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Condition numbers of the column-scaled designs from their information matrices.

    κ(X·D⁻¹) = √(λmax/λmin) of D⁻¹XᵀWXD⁻¹; the flag marks sweeps whose estimate is too large
    (or not positive) to trust, which the caller re-examines with an SVD.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        scaled = gram / (scale[:, :, None] * scale[:, None, :])
        lam = np.linalg.eigvalsh(scaled)
        cond = np.sqrt(lam[:, -1] / lam[:, 0])
    flagged = ~((lam[:, 0] > 0) & (cond <= GRAM_CONDITION_LIMIT))
    return cond, flagged


def _svd_fallback(theta: FloatArray, s: FloatArray, c: FloatArray, w: FloatArray | None,
                  y: FloatArray, scale: FloatArray, flat_index: npt.NDArray[np.intp],
                  lead: tuple[int, ...]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Condition numbers, LS solutions and (XᵀWX)⁻¹ of ill-conditioned sweeps from an SVD.

    Raises DesignError for the first rank-deficient sweep, by the same test as the single-sweep
    fit. The SVD route loses digits like ε·κ rather than the normal equations' ε·κ², so for
    these sweeps the batch is at least as accurate as :func:`harness.core.fit.fit`.
    """
    # an all-zero column (e.g. only 0° and 180°) keeps scale 1 so that its zero singular value,
    # not a division by zero, reports it
    scale = np.where(scale == 0, 1.0, scale)
    sw = np.ones_like(y) if w is None else np.sqrt(w)
    xw = np.stack([s * sw, c * sw, sw], axis=2)  # (f, P, 3)
    u, sv, vt = np.linalg.svd(xw / scale[:, None, :], full_matrices=False)
    deficient = sv[:, -1] <= _RANK_RTOL * sv[:, 0]
    if deficient.any():
        bad = int(np.flatnonzero(deficient)[0])
        where = _sweep_index(int(flat_index[bad]), lead)
        _, distinct = _arc_deg(np.degrees(theta[bad]))
        if distinct < 3:
            raise DesignError(f"sweep {where}: design has {distinct} distinct angle(s): at least "
                              "3 are needed")
        rank = int(np.sum(sv[bad] > _RANK_RTOL * sv[bad, 0]))
        raise DesignError(f"sweep {where}: design is rank-deficient ({rank} of 3 columns "
                          "identifiable): the angles cannot separate sin, cos, offset")
    # solve the column-scaled problem X·D⁻¹ = U·S·Vᵀ, then undo the scaling D
    uty = np.einsum("fpi,fp->fi", u, y * sw)
    beta = np.einsum("fij,fi->fj", vt, uty / sv) / scale
    v_scaled = vt.transpose(0, 2, 1) / scale[:, :, None]  # D⁻¹·V
    info_inv = (v_scaled / sv[:, None, :] ** 2) @ v_scaled.transpose(0, 2, 1)
    return sv[:, 0] / sv[:, -1], beta, info_inv
