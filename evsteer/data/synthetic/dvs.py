"""DAVIS346 DVS (event) model after v2e and ESIM, driven by the same irradiance as the APS.

Per pixel: log photocurrent with a linear segment near black, an intensity-dependent first-order low-pass
(photoreceptor bandwidth, so dark pixels lag), a memorised reference level ``base``, ON/OFF thresholds drawn once
per pixel (mismatch), and the time of its last event (refractory period). Between two renders the filtered log
intensity is linear in time, so every threshold crossing gets its exact interpolated time stamp (ESIM). Shot noise
(Bernoulli, highest in the dark) and leak (slow drift of ``base`` toward ON events) are added on top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evsteer.data.ddd17 import EVENT_DTYPE
from evsteer.data.synthetic.render import HEIGHT, WIDTH


@dataclass
class DvsParams:
    """Event sensor constants; see conf/synth/condition/*.yaml for what each means physically."""

    threshold: float
    threshold_sigma: float
    refractory_us: float
    cutoff_hz: float
    cutoff_irradiance: float
    cutoff_min_frac: float
    knee: float
    shot_noise_hz: float
    shot_white: float
    leak_hz: float


def log_response(irradiance: np.ndarray, knee: float) -> np.ndarray:
    """log(E) above ``knee``, continued linearly (same value and slope) below it, so black maps to a finite level."""
    e = np.asarray(irradiance, np.float32)
    out = np.log(np.maximum(e, np.float32(knee)))
    dark = e < knee
    if dark.any():
        out[dark] += (e[dark] - np.float32(knee)) / np.float32(knee)
    return out


class DvsSensor:
    """Event pixel array; feed it successive irradiance renders with ``step``."""

    def __init__(self, params: DvsParams, rng: np.random.Generator, irradiance: np.ndarray, t_us: float):
        self.p = params
        self.rng = rng
        n = HEIGHT * WIDTH
        floor = 0.01
        self.theta_on = np.maximum(rng.normal(params.threshold, params.threshold_sigma, n), floor).astype(np.float32)
        self.theta_off = np.maximum(rng.normal(params.threshold, params.threshold_sigma, n), floor).astype(np.float32)
        self.leak = (params.leak_hz * self.theta_on * rng.uniform(0.5, 1.5, n)).astype(np.float32)  # log units / s
        self.lp = log_response(irradiance.ravel(), params.knee)
        # start each pixel somewhere between two events, as a sensor that has been running
        self.base = self.lp - rng.uniform(0, 1, n).astype(np.float32) * self.theta_on
        self.last_t = np.full(n, -1e12)
        self.t = float(t_us)

    def _filter(self, irradiance: np.ndarray, dt_s: float) -> np.ndarray:
        """One step of the photoreceptor low-pass toward the new log intensity (exact for any step length)."""
        p = self.p
        target = log_response(irradiance, p.knee)
        rate = np.float32(-dt_s * 2 * np.pi * p.cutoff_hz)
        if irradiance.min() >= p.cutoff_irradiance:  # all pixels at full bandwidth
            eps = -np.expm1(rate)
        else:
            frac = np.clip(irradiance * np.float32(1.0 / p.cutoff_irradiance), p.cutoff_min_frac, 1.0)
            eps = -np.expm1(frac * rate)
        target -= self.lp
        target *= eps
        target += self.lp
        return target

    def step(self, irradiance: np.ndarray, t1_us: float) -> np.ndarray:
        """Advance to ``t1_us`` with the new render; returns the step's events (EVENT_DTYPE, unsorted, device µs)."""
        p = self.p
        t0 = self.t
        dt = t1_us - t0
        e = irradiance.ravel()
        lp0 = self.lp
        lp1 = self._filter(e, dt * 1e-6)
        if p.leak_hz > 0:
            self.base -= self.leak * np.float32(dt * 1e-6)
        d = lp1 - self.base
        cand = np.flatnonzero((d > self.theta_on) | (d < -self.theta_off))
        events = [self._crossings(cand, lp0[cand], lp1[cand], d[cand], t0, dt)]
        if p.shot_noise_hz > 0:
            events.append(self._shot_noise(e, lp1, t0, dt))
        self.lp, self.t = lp1, float(t1_us)
        return np.concatenate(events)

    def _crossings(self, idx, lp0, lp1, d, t0, dt) -> np.ndarray:
        """Events of the pixels ``idx`` whose filtered log crossed one or more thresholds during the step."""
        sign = np.where(d > 0, 1.0, -1.0)
        theta = np.where(d > 0, self.theta_on[idx], self.theta_off[idx]).astype(np.float64)
        n = np.floor(np.abs(d) / theta).astype(np.int64)
        change = (lp1 - lp0).astype(np.float64)
        moving = sign * change > 1e-9
        # crossing k at fraction a + b k of the step (ESIM); pixels already beyond a level cross at once
        safe = np.where(moving, change, 1.0)
        a = np.where(moving, (self.base[idx] - lp0) / safe, 0.0)
        b = np.where(moving, sign * theta / safe, 0.0)
        refr = self.p.refractory_us
        spacing = b * dt
        ready = (self.last_t[idx] + refr - t0) / dt
        with np.errstate(divide="ignore", invalid="ignore"):
            k_first = np.where(
                moving, np.ceil((ready - a) / np.where(moving, b, 1.0)), np.where(ready <= 1.0, n, n + 1)
            )
            step = np.where(spacing > 0, np.ceil(refr / np.where(spacing > 0, spacing, 1.0)), 1.0)
        k_first = np.maximum(k_first, 1).astype(np.int64)
        step = np.maximum(step, 1).astype(np.int64)
        count = np.where(k_first <= n, (n - k_first) // step + 1, 0)
        emit = count > 0
        idx, sign, theta, a, b, k_first, step, count = (v[emit] for v in (idx, sign, theta, a, b, k_first, step, count))
        k_last = k_first + (count - 1) * step
        self.base[idx] += (sign * theta * k_last).astype(np.float32)
        total = int(count.sum())
        group = np.repeat(np.arange(len(idx)), count)
        rank = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        k = k_first[group] + rank * step[group]
        frac = np.clip(a[group] + b[group] * k, 0.0, 1.0)
        frac = np.where(b[group] > 0, frac, 1.0)
        t = np.rint(t0 + frac * dt)
        self.last_t[idx] = t0 + np.where(b > 0, np.clip(a + b * k_last, 0, 1), 1.0) * dt
        out = np.empty(total, EVENT_DTYPE)
        pix = idx[group]
        out["t"], out["y"], out["x"], out["p"] = t, pix // WIDTH, pix % WIDTH, sign[group] > 0
        return out

    def _shot_noise(self, e: np.ndarray, lp1: np.ndarray, t0: float, dt: float) -> np.ndarray:
        """Bernoulli noise events: rate shot_noise_hz at black falling to a quarter of it at ``shot_white``."""
        p = self.p
        n_pix = len(e)
        n_cand = self.rng.poisson(p.shot_noise_hz * n_pix * dt * 1e-6)
        pix = self.rng.integers(0, n_pix, n_cand)
        brightness = np.clip(e[pix] / p.shot_white, 0.0, 1.0)
        keep = self.rng.random(n_cand) < 1.0 - 0.75 * brightness
        pix = np.unique(pix[keep])
        t = np.rint(t0 + self.rng.random(len(pix)) * dt)
        on = self.rng.random(len(pix)) < 0.5
        self.base[pix] = lp1[pix]
        self.last_t[pix] = t
        out = np.empty(len(pix), EVENT_DTYPE)
        out["t"], out["y"], out["x"], out["p"] = t, pix // WIDTH, pix % WIDTH, on
        return out
