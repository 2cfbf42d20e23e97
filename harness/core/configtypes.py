"""The frozen values a station file and a product spec are read into.

The planner and the station-time model compute on them and the drivers read a plate's slots
from them, so they live in the core; reading and checking the files (TOML, one line per
problem) is :mod:`harness.station.config`'s, which re-exports every class here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.core.assembly import Assembly
from harness.core.model import nominal_scale_mps2_per_code


@dataclass(frozen=True)
class Limit:
    """One acceptance limit: |value| must stay within ``limit`` (units in ``unit``)."""

    name: str
    limit: float
    unit: str


@dataclass(frozen=True)
class ProductSpec:
    """Limits, the decision rule and the statistical thresholds of the acceptance."""

    product: str
    limits: dict[str, Limit]
    guard_band_u: float
    repeatability_p_min: float
    convergence_max_n: int | None
    convergence_tolerance_u: float
    compensation_rms_mps2: float
    compensation_factor: float
    sha256: str
    source: str
    content: dict[str, Any] = field(default_factory=dict)
    #: the estimate must have converged within this fraction of a run's positions
    convergence_max_fraction: float = 0.99
    #: a run with fewer positions cannot show convergence (nor its absence): FAIL
    convergence_min_positions: int = 30
    #: the spec file's text, whose SHA-256 ``sha256`` is (journals and passports carry it, so a
    #: verifier recomputes the hash and the limits from it)
    text: str = ""
    #: ``[assembly]``: largest RMS vector error (m/s²) over the held-out orientations after
    #: compensation, and how many times smaller than before (nominal) it must be; None: no
    #: vector check (a per-axis product)
    vector_error_mps2: float | None = None
    vector_error_factor: float = 10.0
    #: ``[assembly] k2_limit_per_g``: largest |K2·g| where the plan fits K2 (None: reported only)
    k2_limit_per_g: float | None = None

    def convergence_limit(self, positions: int) -> int:
        """Largest acceptable ``converged_at`` for a run of ``positions`` measurements:
        ``floor(max_fraction·positions)``, and at most ``max_n`` if the spec gives one (an
        absolute limit written for one plan length would fail every longer plan)."""
        limit = math.floor(self.convergence_max_fraction * positions + 1e-9)
        return limit if self.convergence_max_n is None else min(limit, self.convergence_max_n)

    def to_dict(self) -> dict[str, Any]:
        return {
            "product": self.product,
            "limits": {k: {"limit": v.limit, "unit": v.unit} for k, v in self.limits.items()},
            "guard_band_u": self.guard_band_u,
            "repeatability_p_min": self.repeatability_p_min,
            "convergence_max_n": self.convergence_max_n,
            "convergence_tolerance_u": self.convergence_tolerance_u,
            "convergence_max_fraction": self.convergence_max_fraction,
            "convergence_min_positions": self.convergence_min_positions,
            "compensation_rms_mps2": self.compensation_rms_mps2,
            "compensation_factor": self.compensation_factor,
            **({} if self.vector_error_mps2 is None else {
                "vector_error_mps2": self.vector_error_mps2,
                "vector_error_factor": self.vector_error_factor,
                "k2_limit_per_g": self.k2_limit_per_g}),
            "sha256": self.sha256,
        }


@dataclass(frozen=True)
class AxisConfig:
    """One sensitivity axis of a slot: which ADC reads it and how the chain is set up."""

    name: str
    address: int
    data_rate_sps: int
    pga: int
    vdd_v: float
    sensitivity_v_per_g: float
    phase_deg: dict[str, float]

    @property
    def k0_mps2_per_code(self) -> float:
        return nominal_scale_mps2_per_code(vdd_v=self.vdd_v,
                                           sensitivity_v_per_g=self.sensitivity_v_per_g,
                                           data_rate_sps=self.data_rate_sps, pga=self.pga)


@dataclass(frozen=True)
class HoldoutConfig:
    """Orientations measured after the plan's runs and kept out of the fit: the units in
    ``mounting`` at each of ``angles_deg``; the passport's vector error is measured on them."""

    mounting: str
    angles_deg: tuple[float, ...]


@dataclass(frozen=True)
class SlotConfig:
    """A place on the plate; ``unit`` is None when serials come from the command line."""

    index: int
    unit: str | None
    bus: int
    axes: tuple[AxisConfig, ...]


@dataclass(frozen=True)
class PlanConfig:
    """The sweep: table angles in order, samples per position, settling after each move
    (station s) and how the ADCs are read (:data:`harness.station.config.ADC_MODES`)."""

    kind: str
    angles_deg: tuple[float, ...]
    samples: int
    settle_s: float
    adc_mode: str = "single-shot"

    @property
    def single_shot(self) -> bool:
        return self.adc_mode == "single-shot"


@dataclass(frozen=True)
class TableConfig:
    """What the tilt table can do, for planning and for the station-time minimum: its travel
    (degrees), top speed (deg/s), acceleration (deg/s², None: instant), and the controller's
    in-position time after a move (s)."""

    min_deg: float
    max_deg: float
    max_speed_deg_s: float
    accel_deg_s2: float | None
    in_position_s: float


@dataclass(frozen=True)
class StationConfig:
    """Everything a station file says; paths are resolved against the file's folder."""

    station_id: str
    g_mps2: float
    g_source: str
    stage: dict[str, Any]
    slots: tuple[SlotConfig, ...]
    plan: PlanConfig
    runs: int
    mountings: tuple[str, ...]
    table: TableConfig | None
    product_spec: Path
    reports_dir: Path
    key_file: Path | None
    sha256: str
    source: str
    extra: dict[str, Any] = field(default_factory=dict)
    #: ``[i2c] simulated = true``: the ADS1100 driver reads simulated units on simulated buses
    #: (for bringing up a real stage before the plate is wired)
    simulated_i2c: bool = False
    #: the units' 3-D assembly (axis directions in the unit's frame); None: the per-axis
    #: in-plane passport of today's two-axis unit
    assembly: Assembly | None = None
    holdout: tuple[HoldoutConfig, ...] = ()

    def mounting_of_run(self, run: int) -> str:
        if run >= self.runs:
            return self.holdout[run - self.runs].mounting
        return self.mountings[run % len(self.mountings)]

    @property
    def total_runs(self) -> int:
        """The plan's runs and then one per held-out block."""
        return self.runs + len(self.holdout)

    def angles_of_run(self, run: int) -> tuple[float, ...]:
        """Table angles (deg) of run ``run`` (0-based; the held-out blocks follow the runs)."""
        if run >= self.runs:
            return self.holdout[run - self.runs].angles_deg
        return self.plan.angles_deg
