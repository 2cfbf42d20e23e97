"""Write examples/paper_sweep.csv: the paper's plan (0…90° in 1° steps, four runs) for a dual-axis
ADXL203 (5 V, 1 V/g) read by ADS1100s at 8 SPS, PGA 1, 16 samples averaged per position.

Deterministic (seeded); rerun to regenerate: ``./dev python examples/make_paper_sweep.py``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from harness.core.model import nominal_scale_mps2_per_code, predict_codes

G_MPS2 = 9.80665
SAMPLES = 16
NOISE_MPS2 = 0.23e-3 * G_MPS2  # per-sample white noise (calibration notes §5.4)
TRUTH = {  # axis: (nominal phase, bias m/s², scale error, misalignment deg)
    "X": (0.0, 0.402, 1.2e-3, 0.95),
    "Y": (90.0, 0.142, -0.8e-3, 2.39),
}


def main() -> None:
    k0 = nominal_scale_mps2_per_code(vdd_v=5.0, sensitivity_v_per_g=1.0, data_rate_sps=8, pga=1)
    rng = np.random.default_rng(20261212)
    angles = np.arange(0.0, 91.0)
    out = Path(__file__).with_name("paper_sweep.csv")
    with out.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["axis", "run", "angle_deg", "phase_deg", "t_s", "code", "code_std", "n"])
        for axis, (phase, bias, scale_err, mis) in TRUTH.items():
            for run in range(1, 5):
                ideal = predict_codes(angles, bias_mps2=bias,
                                      scale_mps2_per_code=k0 * (1 + scale_err),
                                      misalignment_deg=mis, phase_deg=phase, g_mps2=G_MPS2)
                sigma = NOISE_MPS2 / k0
                for i, (a, c) in enumerate(zip(angles, ideal, strict=True)):
                    samples = np.round(c + rng.normal(0.0, sigma, SAMPLES))
                    w.writerow([axis, run, f"{a:.1f}", f"{phase:.1f}", f"{i * 4.0:.1f}",
                                f"{samples.mean():.4f}",
                                f"{samples.std(ddof=1) / math.sqrt(SAMPLES):.4f}", SAMPLES])


if __name__ == "__main__":
    main()
