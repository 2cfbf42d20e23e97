"""Compensation: the acceleration vector from the codes of n ≥ 3 calibrated axes.

Axis i reads N_i = w_i·f + c_i + ε_i (:mod:`harness.core.fit3d`; w_i in codes per m/s², c_i in
codes, ε_i white with standard deviation σ_i codes). Stacking W (n×3), c (n) and Σ = diag(σ²),
the weighted least-squares (minimum-variance linear unbiased) estimate of the specific force is

    f̂ = M·N + o,   M = (WᵀΣ⁻¹W)⁻¹WᵀΣ⁻¹ (3×n, m/s² per code),   o = −M·c (m/s²),

with predicted covariance (WᵀΣ⁻¹W)⁻¹ in (m/s²)² from the codes' noise alone. M is computed as
the pseudo-inverse of the whitened W (SVD), not from the normal equations.

Parameters estimated with errors (δw_i, δc_i) add, to first order, the error
−M·(δW·f + δc): axis i contributes [fᵀ, 1]·δθ_i, so with each axis's 4×4 parameter covariance
Σ_θi (axes fitted independently) the extra covariance at specific force f is
M·diag([fᵀ,1]·Σ_θi·[fᵀ,1]ᵀ)·Mᵀ. For one unit that error is fixed (a systematic error of its
passport), the covariance describes it over repeated calibrations.

The nominal compensation uses k0 and the nominal directions with zero bias: what a unit gives
without its passport.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from harness.core.assembly import Assembly
from harness.core.errors import IdentifiabilityError, InputError
from harness.core.fit3d import Fit3DResult

FloatArray = npt.NDArray[np.float64]
#: Relative singular value of the whitened W below which the axes count as not spanning 3-D.
_RANK_RTOL = 1.0e-10


@dataclass(frozen=True)
class Compensation:
    """f̂ = ``matrix_mps2_per_code``·N + ``offset_mps2`` for the axes ``axes`` (in that order).

    ``noise_covariance_mps2`` is (WᵀΣ⁻¹W)⁻¹ in (m/s²)²; ``w`` (n×3, codes per m/s²), ``c``
    (codes) and ``noise_code_std`` (codes) are the model it inverts; ``parameter_covariances``
    the axes' 4×4 (w, c) covariances, when known; ``kind`` is ``measured`` or ``nominal``.
    """

    axes: tuple[str, ...]
    matrix_mps2_per_code: FloatArray
    offset_mps2: FloatArray
    noise_covariance_mps2: FloatArray
    w: FloatArray
    c: FloatArray
    noise_code_std: FloatArray
    parameter_covariances: tuple[FloatArray, ...] | None = None
    kind: str = "measured"

    def apply(self, codes: npt.ArrayLike) -> FloatArray:
        """f̂ in m/s² from codes (…, n): one reading (n,) gives (3,), m readings (m, n) (m, 3)."""
        n = np.asarray(codes, dtype=np.float64)
        if n.shape[-1:] != (len(self.axes),):
            raise InputError(f"codes: expected {len(self.axes)} per reading (axes "
                             f"{', '.join(self.axes)}), got shape {n.shape}")
        return np.asarray(n @ self.matrix_mps2_per_code.T + self.offset_mps2, dtype=np.float64)

    def covariance_mps2(self, f_mps2: npt.ArrayLike | None = None) -> FloatArray:
        """Predicted covariance of f̂ ((m/s²)²): the noise part, plus the parameters' part at
        the specific force ``f_mps2`` (3,) when it is given and parameter covariances are
        known."""
        if f_mps2 is None:
            return self.noise_covariance_mps2.copy()
        return self.noise_covariance_mps2 + self.parameter_covariance_mps2(f_mps2)

    def parameter_covariance_mps2(self, f_mps2: npt.ArrayLike) -> FloatArray:
        """First-order covariance of f̂ from the axes' parameter errors at specific force f
        (3,) in m/s² (see the module's docstring); InputError without parameter covariances."""
        if self.parameter_covariances is None:
            raise InputError("this compensation carries no parameter covariances")
        f = np.asarray(f_mps2, dtype=np.float64)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise InputError(f"f_mps2: expected 3 finite numbers (m/s²), got shape {f.shape}")
        x = np.append(f, 1.0)
        v = np.array([x @ cov @ x for cov in self.parameter_covariances])
        m = self.matrix_mps2_per_code
        return np.asarray((m * v) @ m.T, dtype=np.float64)


    def variances_mps2(self, f_mps2: npt.ArrayLike) -> FloatArray:
        """The diagonal of :meth:`covariance_mps2` for many specific forces at once: (m, 3)
        variances in (m/s²)² for f (m, 3) in m/s² (noise plus the parameters' part)."""
        if self.parameter_covariances is None:
            raise InputError("this compensation carries no parameter covariances")
        f = np.atleast_2d(np.asarray(f_mps2, dtype=np.float64))
        if f.ndim != 2 or f.shape[1] != 3 or not np.all(np.isfinite(f)):
            raise InputError(f"f_mps2: expected finite rows of 3 components (m/s²), got shape "
                             f"{f.shape}")
        x = np.column_stack([f, np.ones(f.shape[0])])  # [fᵀ, 1] per row
        # v[r, i] = x_r·Σ_i·x_r: the variance of axis i's predicted code at row r
        v = np.stack([np.einsum("rj,jk,rk->r", x, cov, x) for cov in self.parameter_covariances],
                     axis=1)
        return np.asarray(np.diag(self.noise_covariance_mps2)[None, :]
                          + v @ (self.matrix_mps2_per_code**2).T, dtype=np.float64)


def _matrix(name: str, value: npt.ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected numbers") from None
    if arr.shape != shape:
        raise InputError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: expected finite numbers")
    return arr


def compensation(
    w: npt.ArrayLike,
    c: npt.ArrayLike,
    noise_code_std: npt.ArrayLike,
    *,
    axes: Sequence[str] | None = None,
    parameter_covariances: Sequence[npt.ArrayLike] | None = None,
    kind: str = "measured",
) -> Compensation:
    """The weighted least-squares compensation of axes with rows w_i of W (n×3, codes per m/s²),
    offsets c (n, codes) and noise σ_i (codes; one value or n). Raises IdentifiabilityError
    naming the unseen direction when the axes do not span 3-D."""
    wm = np.atleast_2d(np.asarray(w, dtype=np.float64))
    n = wm.shape[0]
    if wm.ndim != 2 or wm.shape[1] != 3:
        raise InputError(f"w: expected shape (n, 3), got {wm.shape}")
    if n < 3:
        raise InputError(f"compensation needs at least 3 axes, got {n}")
    wm = _matrix("w", wm, (n, 3))
    cv = _matrix("c", c, (n,))
    sig = np.asarray(noise_code_std, dtype=np.float64)
    sig = np.full(n, float(sig)) if sig.ndim == 0 else sig
    sig = _matrix("noise_code_std", sig, (n,))
    if not np.all(sig > 0):
        raise InputError("noise_code_std: expected every axis's noise > 0 codes (an exact axis "
                         "would have infinite weight)")
    names = tuple(axes) if axes is not None else tuple(str(i + 1) for i in range(n))
    if len(names) != n:
        raise InputError(f"axes: expected {n} names, got {len(names)}")
    covs: tuple[FloatArray, ...] | None = None
    if parameter_covariances is not None:
        if len(parameter_covariances) != n:
            raise InputError(f"parameter_covariances: expected {n} (one 4×4 per axis), got "
                             f"{len(parameter_covariances)}")
        covs = tuple(_matrix(f"parameter_covariances[{i}]", cv_i, (4, 4))
                     for i, cv_i in enumerate(parameter_covariances))
    ww = wm / sig[:, None]  # whitened: unit noise per row
    _, sv, vt = np.linalg.svd(ww, full_matrices=True)
    if not sv[-1] > _RANK_RTOL * sv[0]:
        d = vt[-1] if vt[-1][int(np.argmax(np.abs(vt[-1])))] > 0 else -vt[-1]
        shown = ", ".join(f"{0.0 if abs(x) < 1e-12 else x:.6g}" for x in d)
        raise IdentifiabilityError(f"axes {', '.join(names)} do not span 3-D: no axis senses "
                                   f"the direction ({shown}), so the vector cannot be estimated")
    pinv = np.linalg.pinv(ww)  # (WᵀΣ⁻¹W)⁻¹WᵀΣ^{-1/2}
    m = pinv / sig[None, :]
    return Compensation(
        axes=names, matrix_mps2_per_code=np.asarray(m, dtype=np.float64),
        offset_mps2=np.asarray(-m @ cv, dtype=np.float64),
        noise_covariance_mps2=np.asarray(pinv @ pinv.T, dtype=np.float64),
        w=wm.copy(), c=cv.copy(), noise_code_std=sig.copy(), parameter_covariances=covs,
        kind=kind)


def compensation_from_fits(results: Sequence[Fit3DResult],
                           noise_code_std: npt.ArrayLike | None = None) -> Compensation:
    """The measured compensation from fitted axes; σ_i defaults to each fit's residual standard
    deviation √(Σr²/dof) (codes), and the fits' covariances are carried."""
    if not results:
        raise InputError("compensation needs fitted axes, got none")
    if noise_code_std is None:
        noise_code_std = [math.sqrt(float(np.sum(r.residuals_code**2)) / r.dof)
                          for r in results]
    return compensation(np.array([r.w for r in results]), np.array([r.c for r in results]),
                        noise_code_std, axes=[r.axis for r in results],
                        parameter_covariances=[r.covariance for r in results])


def nominal_compensation(assembly: Assembly, k0_mps2_per_code: float | Sequence[float],
                         noise_code_std: npt.ArrayLike = 1.0) -> Compensation:
    """The compensation a unit gets without its passport: nominal directions, k0 (one value or
    per axis, (m/s²)/code), zero bias."""
    n = len(assembly.axes)
    k0 = np.asarray(k0_mps2_per_code, dtype=np.float64)
    k0 = np.full(n, float(k0)) if k0.ndim == 0 else k0
    k0 = _matrix("k0", k0, (n,))
    if not np.all(k0 > 0):
        raise InputError("k0: expected positive scale factors in (m/s²)/code")
    return compensation(assembly.matrix / k0[:, None], np.zeros(n), noise_code_std,
                        axes=assembly.names, kind="nominal")


def vector_error_rms(matrix_mps2_per_code: npt.ArrayLike, offset_mps2: npt.ArrayLike, *,
                     w_true: npt.ArrayLike, c_true: npt.ArrayLike, f_mps2: npt.ArrayLike
                     ) -> float:
    """RMS length (m/s²) of f̂ − f over orientations f (m, 3) in m/s², for noise-free codes of
    the true axes (w_true n×3 codes per m/s², c_true n codes) compensated by (M, o)."""
    m = np.asarray(matrix_mps2_per_code, dtype=np.float64)
    o = np.asarray(offset_mps2, dtype=np.float64)
    wt = np.asarray(w_true, dtype=np.float64)
    f = np.atleast_2d(np.asarray(f_mps2, dtype=np.float64))
    if wt.ndim != 2 or wt.shape[1] != 3:
        raise InputError(f"w_true: expected shape (n, 3), got {wt.shape}")
    n = wt.shape[0]
    _matrix("w_true", wt, (n, 3))
    _matrix("matrix_mps2_per_code", m, (3, n))
    _matrix("offset_mps2", o, (3,))
    ct = _matrix("c_true", c_true, (n,))
    if f.ndim != 2 or f.shape[1] != 3 or not np.all(np.isfinite(f)):
        raise InputError(f"f_mps2: expected finite rows of 3 components, got shape {f.shape}")
    codes = f @ wt.T + ct
    err = codes @ m.T + o - f
    return float(math.sqrt(np.mean(np.sum(err**2, axis=1))))
