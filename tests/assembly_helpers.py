"""Builders for tests of 3-D assembly passports: a true unit with small errors, its calibration
fitted from seeded noisy rows over mountings A and tilt-x, the passport's ``assembly`` block made
from the fits, and a minimal passport that carries it, sealed with a test key.

The block follows the passport format of a 3-D assembly (top-level key ``assembly``): per axis
the fitted numbers and their 4×4 covariance, the compensation (matrix, offset, noise covariance)
and the predicted vector error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from harness.core import compensation as C
from harness.core import fit3d as F3
from harness.core.assembly import Assembly, axis_nominal, named_assembly
from harness.core.frames import plan_up_vectors, uniform_directions
from harness.station.keys import Signer
from harness.station.seal import write_passport

G_MPS2 = 9.80665
#: (m/s²)/code of an ADS1100 at 8 SPS, PGA 1, 5 V supply, a 1 V/g sensor.
K0_MPS2_PER_CODE = G_MPS2 * 5.0 / 32768.0
MOUNTINGS: tuple[str, ...] = ("A", "tilt-x")
#: The paper's table angles, 0…90° in 1° steps, in every mounting.
SWEEP_DEG = np.arange(0.0, 91.0, 1.0)
F_CAL_MPS2 = G_MPS2 * plan_up_vectors((m, SWEEP_DEG) for m in MOUNTINGS)


def _tilted(direction: np.ndarray, angle_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``direction`` turned by ``angle_deg`` about a random axis perpendicular to it."""
    p = np.cross(direction, rng.standard_normal(3))
    p /= np.linalg.norm(p)
    a = math.radians(angle_deg)
    return np.asarray(math.cos(a) * direction + math.sin(a) * p)


def renamed(assembly: Assembly, names: Sequence[str]) -> Assembly:
    """``assembly`` with its axes called ``names`` (passports carry axis names as free text)."""
    return Assembly(assembly.name, tuple(
        axis_nominal(n, a.channel, direction=a.vector)
        for n, a in zip(names, assembly.axes, strict=True)))


@dataclass(frozen=True, eq=False)
class FittedUnit:
    """A true unit (``w_true`` n×3 codes per m/s², ``c_true`` n codes), its fits, the measured
    compensation and the passport block made from them."""

    assembly: Assembly
    w_true: np.ndarray
    c_true: np.ndarray
    noise_code_std: float
    fits: tuple[F3.Fit3DResult, ...]
    compensation: C.Compensation
    block: dict[str, Any]

    @property
    def w_fit(self) -> np.ndarray:
        return np.array([f.w for f in self.fits])

    @property
    def c_fit(self) -> np.ndarray:
        return np.array([f.c for f in self.fits])


def fitted_unit(name: str = "orthogonal-4", *, seed: int = 1, scale_error: float = 0.01,
                tilt_deg: float = 0.7, bias_mps2: float = 0.05, noise_code_std: float = 0.5,
                names: Sequence[str] | None = None) -> FittedUnit:
    """A unit of the built-in assembly ``name`` whose axes are off by up to ``scale_error``
    (relative), ``tilt_deg`` and ``bias_mps2``, calibrated from noisy rows (white noise of
    ``noise_code_std`` codes per row, seeded)."""
    asm = named_assembly(name)
    if names is not None:
        asm = renamed(asm, names)
    rng = np.random.default_rng(seed)
    rows = [F3.linear_parameters(_tilted(a.vector, tilt_deg * rng.uniform(0.5, 1.0), rng),
                                 K0_MPS2_PER_CODE * (1.0 + scale_error * rng.uniform(-1, 1)),
                                 bias_mps2 * rng.uniform(-1, 1))
            for a in asm.axes]
    w = np.array([r[0] for r in rows])
    c = np.array([r[1] for r in rows])
    codes = F_CAL_MPS2 @ w.T + c + noise_code_std * rng.standard_normal((len(F_CAL_MPS2), len(w)))
    fits = F3.fit_axes_3d(asm.names, F_CAL_MPS2, codes, k0_mps2_per_code=K0_MPS2_PER_CODE)
    comp = C.compensation_from_fits(fits, noise_code_std=[noise_code_std] * len(fits))
    block = assembly_block(asm, fits, comp, noise_code_std=noise_code_std)
    return FittedUnit(asm, w, c, noise_code_std, fits, comp, block)


def _list(a: np.ndarray) -> Any:
    return [float(x) for x in a] if a.ndim == 1 else [_list(r) for r in a]


def assembly_block(asm: Assembly, fits: Sequence[F3.Fit3DResult], comp: C.Compensation, *,
                   noise_code_std: float, g_mps2: float = G_MPS2) -> dict[str, Any]:
    """The passport's ``assembly`` block of fitted axes and their compensation."""
    axes: dict[str, Any] = {}
    for nominal, fit in zip(asm.axes, fits, strict=True):
        axes[nominal.name] = {
            "channel": nominal.channel, "nominal_direction": list(nominal.direction),
            "k0_mps2_per_code": fit.k0_mps2_per_code,
            "direction": _list(fit.direction), "direction_u_deg": fit.u.direction_deg,
            "direction_error_deg": fit.angle_to_deg(nominal.vector),
            "bias_mps2": fit.bias_mps2, "bias_mps2_u": fit.u.bias_mps2,
            "scale_mps2_per_code": fit.k_mps2_per_code,
            "scale_mps2_per_code_u": fit.u.k_mps2_per_code,
            "scale_error_ppm": fit.scale_error_ppm, "scale_error_ppm_u": fit.u.scale_error_ppm,
            "w_code_per_mps2": _list(fit.w), "c_code": fit.c,
            "parameter_covariance": _list(fit.covariance),
            "noise_code_std": noise_code_std,
            "residual_rms_mps2": fit.residual_rms_mps2, "n": fit.n,
        }
    f = g_mps2 * uniform_directions(200, seed=3)
    predicted = math.sqrt(float(np.mean(
        [np.trace(comp.parameter_covariance_mps2(fi)) for fi in f])))
    return {
        "name": asm.name, "axes_order": list(asm.names), "g_mps2": g_mps2,
        "mountings": list(MOUNTINGS), "axes": axes,
        "compensation": {
            "model": "f = matrix · N + offset_mps2",
            "matrix": _list(comp.matrix_mps2_per_code), "offset_mps2": _list(comp.offset_mps2),
            "noise_covariance_mps2": _list(comp.noise_covariance_mps2),
        },
        "vector_error": {"predicted_rms_mps2": predicted},
    }


def passport_document(block: dict[str, Any] | None, *, unit: str = "SN0001", lot: str = "L1",
                      verdict: str = "PASS", product: str = "cube-4") -> dict[str, Any]:
    """A minimal schema-2.0 passport (no seal yet) carrying ``block`` (None: no block)."""
    doc: dict[str, Any] = {
        "schema_version": "2.0", "unit": unit, "lot": lot, "attempt": 1, "resumed": 0,
        "product": product, "verdict": verdict,
        "verdict_reason": "all checks pass" if verdict == "PASS" else "bias_mps2 out of limits",
        "axes": {},
    }
    if block is not None:
        doc["assembly"] = block
    return doc


def new_signer() -> Signer:
    """A station key of the test's own (never written to disk)."""
    return Signer(Ed25519PrivateKey.generate())


def write_test_passport(path: Path, doc: dict[str, Any], signer: Signer | None = None
                        ) -> dict[str, Any]:
    """Seal ``doc`` (a fresh key unless ``signer``) and write it as the station does; returns
    the sealed document."""
    return write_passport(path, doc, signer or new_signer())
