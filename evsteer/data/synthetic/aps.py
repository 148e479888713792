"""DAVIS346 APS (frame) model: global-shutter integration of the irradiance, auto-exposure, noise, 10-bit ADC.

The irradiance between two renders is taken as linear in time, so the exposure integral is exact for it: a
frame is the time average of the irradiance over its exposure window, which is where motion blur comes from.
Electrons = irradiance x sensitivity x exposure; photon (Poisson, drawn as a Gaussian of matching variance) and
read noise, a per-pixel gain fixed pattern, clipping at full well (saturation) and quantisation follow, and the
10-bit code is stored left-aligned in uint16 as the camera does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from evsteer.data.synthetic.render import HEIGHT, WIDTH


@dataclass
class ApsParams:
    """Frame sensor constants; see conf/synth/condition/*.yaml for what each means physically."""

    fps: float
    full_well: float
    dynamic_range_db: float
    sensitivity: float
    target: float
    exposure_min_us: float
    exposure_max_frac: float
    ae_rate: float
    gain_fpn: float
    dark_current: float
    adc_bits: int


def window_weights(times: np.ndarray, t_a: float, t_b: float) -> np.ndarray:
    """Weights w_i with sum_i w_i E(times_i) = mean of the piecewise-linear E(t) over [t_a, t_b] (t_a < t_b).

    Parts of the window outside ``times`` are left out (the mean is over the covered part).
    """
    times = np.asarray(times, np.float64)
    w = np.zeros(len(times))
    for j in range(len(times) - 1):
        p, q = max(t_a, times[j]), min(t_b, times[j + 1])
        if q <= p:
            continue
        span = times[j + 1] - times[j]
        f_mid = ((p + q) / 2 - times[j]) / span  # integral of (1 - f) E_j + f E_j+1 over [p, q]
        w[j] += (q - p) * (1 - f_mid)
        w[j + 1] += (q - p) * f_mid
    if w.sum() <= 0:
        w[np.argmin(np.abs(times - t_b))] = 1.0
    return w / w.sum()


class ApsSensor:
    """Turns exposure-averaged irradiance into uint16 frames and adapts its exposure time."""

    def __init__(self, params: ApsParams, rng: np.random.Generator):
        self.params = params
        self.rng = rng
        self.gain = (1 + params.gain_fpn * rng.standard_normal((HEIGHT, WIDTH))).astype(np.float32)
        self.read_noise = params.full_well / 10 ** (params.dynamic_range_db / 20)
        self.period_us = 1e6 / params.fps
        self.exposure_us = float(min(2_000.0, self.max_exposure_us))

    @property
    def max_exposure_us(self) -> float:
        return self.params.exposure_max_frac * self.period_us

    def start_exposure(self, irradiance: np.ndarray) -> None:
        """Set the exposure a settled auto-exposure would pick for this irradiance (so frame 0 is usable)."""
        p = self.params
        mean_e = float(np.mean(irradiance)) * p.sensitivity
        wanted = p.target * p.full_well / max(mean_e, 1e-12) * 1e6
        self.exposure_us = float(np.clip(wanted, p.exposure_min_us, self.max_exposure_us))

    def read(self, mean_irradiance: np.ndarray) -> np.ndarray:
        """One frame from the irradiance (float32 or float64) averaged over the current exposure; then update the
        exposure."""
        p = self.params
        t = self.exposure_us * 1e-6
        noise = self.rng.standard_normal(mean_irradiance.shape, np.float32)
        levels = (1 << p.adc_bits) - 1
        real = mean_irradiance.dtype.type  # the precision NumPy took the Python constants at (NEP 50)
        code = np.empty(mean_irradiance.shape, real)
        frame = np.empty(mean_irradiance.shape, np.uint16)
        _expose(
            mean_irradiance,
            real(p.sensitivity * t),
            real(p.dark_current * t),
            self.gain,
            real(self.read_noise**2),
            noise,
            real(levels / p.full_well),
            real(levels),
            16 - p.adc_bits,
            code,
            frame,
        )
        measured = float(code.mean()) / levels
        ratio = (p.target / max(measured, 1e-4)) ** p.ae_rate
        self.exposure_us = float(np.clip(self.exposure_us * ratio, p.exposure_min_us, self.max_exposure_us))
        return frame


@njit(cache=True, nogil=True)
def _expose(irradiance, electrons_per_unit, dark, gain, read_var, noise, dn_per_electron, levels, shift, code, frame):
    """Electrons with photon and read noise, clipped and quantised ADC codes (``code``) and the left-aligned frame
    (``frame``), per pixel in one pass: the NumPy array expressions it replaced, their types and order."""
    for i in range(irradiance.shape[0]):
        for j in range(irradiance.shape[1]):
            electrons = (irradiance[i, j] * electrons_per_unit + dark) * gain[i, j]
            electrons = electrons + np.sqrt(electrons + read_var) * noise[i, j]
            c = min(max(np.rint(electrons * dn_per_electron), 0), levels)
            code[i, j] = c
            frame[i, j] = np.uint16(c) << shift
