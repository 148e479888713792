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
from numba import njit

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

    def _gain(self, e: np.ndarray, dt_s: float) -> np.ndarray:
        """The photoreceptor low-pass's step gain ``-expm1(frac * rate)`` (exact for any step length): one value at
        full bandwidth, else one per pixel. ``expm1`` is the step's dearest part, and most pixels share their
        exponent with a clipped bandwidth (at night) or with the pixel before (sky rows), so it is taken once for
        each exponent ``_rate_exponents`` finds fresh."""
        p = self.p
        rate = np.float32(-dt_s * 2 * np.pi * p.cutoff_hz)
        if e.min() >= p.cutoff_irradiance:  # all pixels at full bandwidth
            return np.full(1, -np.expm1(rate), np.float32)
        scale = np.float32(1.0 / p.cutoff_irradiance)
        bounds = np.clip(np.array([0.0, 2.0], (e[:1] * scale).dtype), p.cutoff_min_frac, 1.0)  # frac where clipped
        x, x_ends = np.empty(len(e), bounds.dtype), bounds * rate
        fresh = np.empty(len(e), np.int64)
        n = _rate_exponents(e, scale, bounds, rate, x_ends, x, fresh)
        gain = np.empty_like(x)
        _spread_gains(x, x_ends, -np.expm1(x_ends), -np.expm1(x[fresh[:n]]), gain)
        return gain

    def step(self, irradiance: np.ndarray, t1_us: float) -> np.ndarray:
        """Advance to ``t1_us`` with the new render; returns the step's events (EVENT_DTYPE, unsorted, device µs)."""
        p = self.p
        t0 = self.t
        dt = t1_us - t0
        e = irradiance.ravel()
        e32 = np.asarray(e, np.float32)
        knee = np.float32(p.knee)
        log = np.log(np.maximum(e32, knee))
        lp0, lp1, d = self.lp, np.empty_like(self.lp), np.empty_like(self.lp)
        leak_dt = np.float32(dt * 1e-6 if p.leak_hz > 0 else 0.0)
        _low_pass(log, e32, knee, self._gain(e, dt * 1e-6), lp0, lp1, self.base, self.leak, leak_dt, d)
        cand = np.empty(len(e), np.int64)
        cand = cand[: _beyond_threshold(d, self.theta_on, self.theta_off, cand)]
        events = [self._crossings(cand, lp0[cand], lp1[cand], d[cand], t0, dt)]
        if p.shot_noise_hz > 0:
            events.append(self._shot_noise(e, lp1, t0, dt))
        self.lp, self.t = lp1, float(t1_us)
        return np.concatenate(events)

    def _crossings(self, idx, lp0, lp1, d, t0, dt) -> np.ndarray:
        """Events of the pixels ``idx`` whose filtered log crossed one or more thresholds during the step."""
        return _crossings(
            idx, lp0, lp1, d, self.base, self.last_t, self.theta_on, self.theta_off, self.p.refractory_us, t0, dt
        )

    def _shot_noise(self, e: np.ndarray, lp1: np.ndarray, t0: float, dt: float) -> np.ndarray:
        """Bernoulli noise events: rate shot_noise_hz at black falling to a quarter of it at ``shot_white``."""
        p = self.p
        n_pix = len(e)
        n_cand = self.rng.poisson(p.shot_noise_hz * n_pix * dt * 1e-6)
        pix = self.rng.integers(0, n_pix, n_cand)
        constants = np.array([p.shot_white, 0.0, 0.75, 1.0], e.dtype)  # at e's precision, as NumPy took them
        pix = _noisy_pixels(pix, e, constants, self.rng.random(n_cand))
        t, on = self.rng.random(len(pix)), self.rng.random(len(pix))
        return _shot_events(pix, t, on, t0, dt, lp1, self.base, self.last_t)


@njit(cache=True, nogil=True)
def _rate_exponents(e, scale, bounds, rate, x_ends, x, fresh) -> int:
    """x = clip(e * scale, *bounds) * rate per pixel (NumPy's operations and types), and the pixels whose x is
    neither of ``x_ends`` nor that of the pixel before into ``fresh``; returns their number."""
    n = 0
    for i in range(len(e)):
        xi = min(max(e[i] * scale, bounds[0]), bounds[1]) * rate
        x[i] = xi
        if xi != x_ends[0] and xi != x_ends[1] and (i == 0 or xi != x[i - 1]):
            fresh[n] = i
            n += 1
    return n


@njit(cache=True, nogil=True)
def _spread_gains(x, x_ends, gain_ends, gain_fresh, out):
    """Each pixel's gain into ``out``: that of ``x_ends``, of the pixel before, or the next of ``gain_fresh``."""
    k = 0
    for i in range(len(x)):
        if x[i] == x_ends[0]:
            out[i] = gain_ends[0]
        elif x[i] == x_ends[1]:
            out[i] = gain_ends[1]
        elif i > 0 and x[i] == x[i - 1]:
            out[i] = out[i - 1]
        else:
            out[i] = gain_fresh[k]
            k += 1


@njit(cache=True, nogil=True)
def _low_pass(log, e, knee, gain, lp0, lp1, base, leak, leak_dt, d):
    """``log_response``'s linear part, the low-pass step from ``lp0`` into ``lp1`` (``gain``: one for all pixels or
    one each), the leak of ``base`` (none for ``leak_dt`` 0: x - 0 is x) and each pixel's distance to it into
    ``d``, in one pass. The float32 (for a float64 gain, float64) operations of the NumPy passes this replaced, in
    their order, so bit for bit equal."""
    every = len(gain) > 1
    for i in range(len(log)):
        target = log[i]
        if e[i] < knee:
            target += (e[i] - knee) / knee
        lp = np.float32((target - lp0[i]) * gain[i if every else 0]) + lp0[i]
        lp1[i] = lp
        base[i] -= leak[i] * leak_dt
        d[i] = lp - base[i]


@njit(cache=True, nogil=True)
def _beyond_threshold(d, theta_on, theta_off, out) -> int:
    """The pixels whose distance ``d`` to base is beyond a threshold into ``out``, in order; returns their number."""
    n = 0
    for i in range(len(d)):
        if d[i] > theta_on[i] or d[i] < -theta_off[i]:
            out[n] = i
            n += 1
    return n


@njit(cache=True, nogil=True)
def _crossings(idx, lp0, lp1, d, base, last_t, theta_on, theta_off, refr, t0, dt):
    """The events of the pixels ``idx`` (ESIM: crossing k at fraction a + b k of the step; pixels already beyond a
    level cross at once; none within ``refr`` µs of the one before), pixel by pixel in ``idx`` order, each pixel's
    in time order; moves their ``base`` by the levels crossed and their ``last_t``. The float64 operations of the
    array version this replaced, in its order, so the time stamps are bit for bit the same."""
    m = len(idx)
    first, step, count = np.empty(m, np.int64), np.empty(m, np.int64), np.zeros(m, np.int64)
    a, b = np.empty(m), np.empty(m)
    total = 0
    for j in range(m):
        i = idx[j]
        sign = 1.0 if d[j] > 0 else -1.0
        theta = np.float64(theta_on[i] if d[j] > 0 else theta_off[i])
        n = np.int64(np.floor(np.float64(abs(d[j])) / theta))
        change = np.float64(lp1[j] - lp0[j])
        moving = sign * change > 1e-9
        a[j] = np.float64(base[i] - lp0[j]) / change if moving else 0.0
        b[j] = sign * theta / change if moving else 0.0
        spacing = b[j] * dt
        ready = (last_t[i] + refr - t0) / dt
        if moving:
            k_first = np.ceil((ready - a[j]) / b[j])
        else:
            k_first = np.float64(n if ready <= 1.0 else n + 1)
        first[j] = np.int64(max(k_first, 1.0))
        step[j] = np.int64(max(np.ceil(refr / spacing) if spacing > 0 else 1.0, 1.0))
        if first[j] > n:
            continue
        count[j] = (n - first[j]) // step[j] + 1
        total += count[j]
        k_last = first[j] + (count[j] - 1) * step[j]
        base[i] += np.float32(sign * theta * k_last)
        last_t[i] = t0 + (min(max(a[j] + b[j] * k_last, 0.0), 1.0) if b[j] > 0 else 1.0) * dt
    out = np.empty(total, EVENT_DTYPE)
    e = 0
    for j in range(m):
        for r in range(count[j]):
            k = first[j] + r * step[j]
            frac = min(max(a[j] + b[j] * k, 0.0), 1.0) if b[j] > 0 else 1.0
            event = out[e]
            event.t = np.int64(np.rint(t0 + frac * dt))
            event.y, event.x, event.p = idx[j] // WIDTH, idx[j] % WIDTH, d[j] > 0
            e += 1
    return out


@njit(cache=True, nogil=True)
def _noisy_pixels(pix, e, constants, u):
    """The candidates ``pix`` that fire (``u < 1 - 0.75 clip(e / white, 0, 1)``, ``constants`` white, 0, 0.75, 1),
    sorted and distinct as ``np.unique`` gives them: the NumPy code's operations and types, without its dozen calls
    on a few hundred values."""
    white, zero, three_quarters, one = constants[0], constants[1], constants[2], constants[3]
    kept = np.empty(len(pix), np.int64)
    n = 0
    for k in range(len(pix)):
        brightness = min(max(e[pix[k]] / white, zero), one)
        if u[k] < one - three_quarters * brightness:
            kept[n] = pix[k]
            n += 1
    kept = np.sort(kept[:n])
    m = 0
    for k in range(n):
        if k == 0 or kept[k] != kept[m - 1]:
            kept[m] = kept[k]
            m += 1
    return kept[:m]


@njit(cache=True, nogil=True)
def _shot_events(pix, u_t, u_on, t0, dt, lp1, base, last_t):
    """The noise events of ``pix`` at ``rint(t0 + u_t dt)``, ON where ``u_on < 0.5``; their base and last event
    time set as an event does."""
    out = np.empty(len(pix), EVENT_DTYPE)
    for k in range(len(pix)):
        i = pix[k]
        t = np.rint(t0 + u_t[k] * dt)
        base[i] = lp1[i]
        last_t[i] = t
        event = out[k]
        event.t = np.int64(t)
        event.y, event.x, event.p = i // WIDTH, i % WIDTH, u_on[k] < 0.5
    return out
