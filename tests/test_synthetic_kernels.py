"""The synthetic generator's numba kernels against the NumPy array code they replaced: bit for bit equal."""

from __future__ import annotations

import numpy as np
import pytest

from evsteer.data.ddd17 import EVENT_DTYPE
from evsteer.data.synthetic import load_condition
from evsteer.data.synthetic.aps import ApsSensor
from evsteer.data.synthetic.dvs import DvsSensor, log_response
from evsteer.data.synthetic.recording import _add_weighted, _in_time_order, _time_sorted
from evsteer.data.synthetic.render import (
    ASPHALT,
    ASPHALT_TEX,
    DASH,
    DASH_PERIOD,
    HEADLAMP_DAY,
    HEADLAMP_NIGHT,
    HEIGHT,
    LIGHT_CELL,
    LIGHT_HALF,
    MARKING,
    OBJECT_Z_MAX,
    TAIL_LAMP,
    VERGE,
    VERGE_TEX,
    WIDTH,
    Renderer,
    shift_rows,
)
from evsteer.data.synthetic.road import OBJECT_KINDS, make_road
from evsteer.data.synthetic.traffic import Billboards


def numpy_ground(rd: Renderer, centre, along, cos_rel, psi):
    """The ground rows as the array expressions computed them before the kernel (and where the sun's sprite is)."""
    light, road = rd.light, rd.road
    col = lambda v: v[:, None]  # noqa: E731
    r = (rd.xz - col(centre.astype(np.float32))) * col(cos_rel.astype(np.float32))
    a = col(along)
    ia = (a * col(rd.tex_inv_a)).astype(np.int64) & col(rd.tex_mask_a)
    ir = np.floor(r * col(rd.tex_inv_r)).astype(np.int32) & col(rd.tex_mask_r)
    tex = rd.tex[(col(rd.tex_off) + ia * col(rd.tex_stride)) + ir]
    inv_w, abs_r, k = col(rd.inv_width_px), np.abs(r), np.float32(rd.texture)
    on_road = np.clip((rd.half_road - abs_r) * inv_w + 0.5, 0.0, 1.0)
    albedo = np.maximum(
        (VERGE + on_road * (ASPHALT - VERGE)) * (1 + k * tex * (VERGE_TEX + on_road * (ASPHALT_TEX - VERGE_TEX))),
        0.01,
    )
    edge = np.clip((col(rd.line_reach) - np.abs(abs_r - road.lane_width)) * inv_w, 0.0, col(rd.line_cap))
    lo, hi = along - rd.footprint_along / 2, along + rd.footprint_along / 2
    covered = (
        np.floor(hi / DASH_PERIOD) * DASH
        + np.minimum(hi % DASH_PERIOD, DASH)
        - np.floor(lo / DASH_PERIOD) * DASH
        - np.minimum(lo % DASH_PERIOD, DASH)
    )
    duty = col((covered / rd.footprint_along).astype(np.float32))
    albedo += (MARKING - albedo) * np.maximum(
        edge, np.clip((col(rd.line_reach) - abs_r) * inv_w, 0.0, col(rd.line_cap)) * duty
    )
    if rd.uniform_light:
        irradiance = rd.light_map[0]
    else:
        n_a, n_r = rd.light_shape
        la = np.clip((a / LIGHT_CELL).astype(np.int64), 0, n_a - 1) * n_r
        lr = np.clip(((r + np.float32(LIGHT_HALF)) * np.float32(1 / LIGHT_CELL)).astype(np.int32), 0, n_r - 1)
        irradiance = rd.light_map[la + lr]
    if light.headlights > 0:
        irradiance = irradiance + rd.headlight
    ground, sprite = albedo * irradiance, None
    az = float(np.angle(np.exp(1j * (np.radians(light.sun_azimuth_deg) + road.theta[0] - psi))))
    if light.sun > 0 and abs(az) < np.radians(80):
        start = int(np.clip(round(1.5 * WIDTH - (rd.cx - rd.fx * np.tan(az))), 0, 2 * WIDTH))
        sprite = slice(start, start + WIDTH)
        ground *= rd.specular_sprite[:, sprite]
    image = rd.sky.copy()
    image[rd.g0 :] = ground * col(rd.haze) + rd.hazy_sky
    return image, on_road, sprite


def numpy_paint(rd: Renderer, image, x, y, psi, traffic: Billboards) -> None:
    """The billboards painted one by one with array operations, as before the kernel."""
    fields = ("x", "y", "width", "height", "albedo", "kind")
    every = Billboards(*(np.r_[getattr(rd.roadside, f), getattr(traffic, f)] for f in fields))
    phase = np.r_[rd.obj_phase, np.zeros(len(traffic.x))]
    lit_windows = np.r_[rd.obj_lit < 0.5, np.zeros(len(traffic.x), bool)]
    light, fx = rd.light, rd.fx
    dx, dy = every.x - x, every.y - y
    f, right = dx * np.cos(psi) + dy * np.sin(psi), dx * np.sin(psi) - dy * np.cos(psi)
    u_mid = rd.cx + fx * right / np.maximum(f, 1e-3)
    half_w = fx * every.width / 2 / np.maximum(f, 1e-3)
    in_view = (f > np.maximum(2.0, 0.7 * every.width)) & (f < OBJECT_Z_MAX)
    visible = np.flatnonzero(in_view & (u_mid + half_w > 0) & (u_mid - half_w < WIDTH))
    h_cam, night = rd.camera.height, light.headlights > 0
    for i in visible[np.argsort(-f[visible])]:
        fi = f[i]
        u0, u1 = u_mid[i] - half_w[i], u_mid[i] + half_w[i]
        v1, v0 = rd.v_horizon + fx * h_cam / fi, rd.v_horizon - fx * (every.height[i] - h_cam) / fi
        r0, r1 = max(int(v0), 0), min(int(np.ceil(v1)), HEIGHT)
        c0, c1 = max(int(np.floor(u0)), 0), min(int(np.ceil(u1)), WIDTH)
        if r1 <= r0 or c1 <= c0:
            continue
        lit = light.ambient + light.sun * 0.6
        if night and abs(right[i]) < 0.4 * fi:
            lit += light.headlights * 100.0 / max(fi, 4.0) ** 2
        kind = OBJECT_KINDS[every.kind[i]]
        value = np.full((r1 - r0, c1 - c0), every.albedo[i] * lit, np.float32)
        rows = ((np.arange(r0, r1) - v0) / (v1 - v0))[:, None]
        cols = ((np.arange(c0, c1) + 0.5 - u0) / (u1 - u0))[None, :]
        shape = value.shape
        if kind == "building":
            windows = (rows * every.height[i] / 3.0) % 1 < 0.5
            windows = windows & ((cols * every.width[i] / 2.5 + phase[i]) % 1 < 0.45)
            value[windows & (rows < 0.85)] = 0.08 * lit + light.windows * lit_windows[i]
        elif kind == "tree":
            trunk = (rows > 0.6) & (np.abs(cols - 0.5) > 0.1)
            value *= 0.7 + 0.6 * ((rows * 7 + cols * 5 + phase[i]) % 1)
            value[trunk] = image[r0:r1, c0:c1][trunk]
        elif kind == "lamp":
            value[np.broadcast_to(rows < 0.06, shape)] = light.lamp_head + every.albedo[i] * lit
        elif kind == "fence":
            gaps = np.broadcast_to((rows > 0.12) & (rows < 0.9) & ((cols * 10) % 1 > 0.25), shape)
            value[gaps] = image[r0:r1, c0:c1][gaps]
        elif kind.startswith("car"):
            value[np.broadcast_to((rows > 0.06) & (rows < 0.38) & (np.abs(cols - 0.5) < 0.42), shape)] = 0.04 * lit
            value[np.broadcast_to(rows > 0.82, shape)] = 0.02 * lit
            lamps = np.broadcast_to((rows > 0.5) & (rows < 0.64) & (np.abs(np.abs(cols - 0.5) - 0.36) < 0.09), shape)
            if kind == "car_oncoming":
                value[lamps] += HEADLAMP_NIGHT if night else HEADLAMP_DAY
            elif night:
                value[lamps] += TAIL_LAMP
        haze = np.exp(-fi / light.visibility)
        value = value * haze + image[r0:r1, c0:c1] * (1 - haze)
        cover = np.clip(np.minimum(np.arange(c0, c1) + 1, u1) - np.maximum(np.arange(c0, c1), u0), 0, 1)
        region = image[r0:r1, c0:c1]
        region += (value - region) * cover[None, :].astype(np.float32)


@pytest.mark.parametrize("condition", ["day_sun", "evening"])
def test_render_kernels_equal_the_array_code(condition):
    rng = np.random.default_rng(5)
    road = make_road(400, ["urban"], rng, lamp_spacing=30.0)
    cond = load_condition(condition)
    rd = Renderer(road, cond.light, rng)
    kinds = [OBJECT_KINDS.index(k) for k in ("car_ahead", "car_oncoming")]
    for s in (40.0, 120.0, 200.0):
        i = int(road.index(s))
        x, y, psi = road.x[i] - 0.3, road.y[i] - 1.75, road.theta[i] + 0.02
        ahead = road.offset_point(np.array([s + 12.0, s + 30.0]), np.array([-1.75, 1.75]))
        size = np.array([1.8, 1.7]), np.array([1.5, 1.4]), np.array([0.3, 0.6])
        traffic = Billboards(*ahead, *size, np.array(kinds))
        image, on_road = rd.render(x, y, psi, s, 0.4, traffic=traffic, road_mask=True)
        centre, along, cos_rel = rd._road_ahead(x, y, psi, s)
        expected, expected_road, sprite = numpy_ground(rd, centre, along, cos_rel, psi)
        bare = expected[rd.g0 :].copy()
        numpy_paint(rd, expected, x, y, psi, traffic)
        mask = np.zeros((HEIGHT, WIDTH), np.float32)
        mask[rd.g0 :] = (expected_road > 0.5) & (expected[rd.g0 :] == bare)
        if sprite is not None:
            expected += rd.glare_sprite[:, sprite]
        rows = rd.fx * np.tan(np.radians(0.4))
        np.testing.assert_array_equal(image, shift_rows(expected, rows))
        np.testing.assert_array_equal(on_road, shift_rows(mask, rows) > 0.5)


class NumpyDvs(DvsSensor):
    """The DVS step as array code, before the kernels."""

    def step(self, irradiance, t1_us):
        p, t0 = self.p, self.t
        dt = t1_us - t0
        e = irradiance.ravel()
        target = log_response(e, p.knee)
        rate = np.float32(-dt * 1e-6 * 2 * np.pi * p.cutoff_hz)
        if e.min() >= p.cutoff_irradiance:
            eps = -np.expm1(rate)
        else:
            eps = -np.expm1(np.clip(e * np.float32(1.0 / p.cutoff_irradiance), p.cutoff_min_frac, 1.0) * rate)
        lp_all = ((target - self.lp) * eps).astype(np.float32) + self.lp  # in place on float32 before
        if p.leak_hz > 0:
            self.base -= self.leak * np.float32(dt * 1e-6)
        d = lp_all - self.base
        idx = np.flatnonzero((d > self.theta_on) | (d < -self.theta_off))
        lp0, lp1, d = self.lp[idx], lp_all[idx], d[idx]
        sign = np.where(d > 0, 1.0, -1.0)
        theta = np.where(d > 0, self.theta_on[idx], self.theta_off[idx]).astype(np.float64)
        n = np.floor(np.abs(d) / theta).astype(np.int64)
        change = (lp1 - lp0).astype(np.float64)
        moving = sign * change > 1e-9
        safe = np.where(moving, change, 1.0)
        a = np.where(moving, (self.base[idx] - lp0) / safe, 0.0)
        b = np.where(moving, sign * theta / safe, 0.0)
        refr = p.refractory_us
        spacing, ready = b * dt, (self.last_t[idx] + refr - t0) / dt
        with np.errstate(divide="ignore", invalid="ignore"):
            k_first = np.where(
                moving, np.ceil((ready - a) / np.where(moving, b, 1.0)), np.where(ready <= 1.0, n, n + 1)
            )
            step = np.where(spacing > 0, np.ceil(refr / np.where(spacing > 0, spacing, 1.0)), 1.0)
        k_first, step = np.maximum(k_first, 1).astype(np.int64), np.maximum(step, 1).astype(np.int64)
        count = np.where(k_first <= n, (n - k_first) // step + 1, 0)
        emit = count > 0
        idx, sign, theta, a, b = (v[emit] for v in (idx, sign, theta, a, b))
        k_first, step, count = (v[emit] for v in (k_first, step, count))
        k_last = k_first + (count - 1) * step
        self.base[idx] += (sign * theta * k_last).astype(np.float32)
        group = np.repeat(np.arange(len(idx)), count)
        rank = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
        k = k_first[group] + rank * step[group]
        frac = np.where(b[group] > 0, np.clip(a[group] + b[group] * k, 0.0, 1.0), 1.0)
        self.last_t[idx] = t0 + np.where(b > 0, np.clip(a + b * k_last, 0, 1), 1.0) * dt
        out = np.empty(len(group), EVENT_DTYPE)
        pix = idx[group]
        out["t"], out["y"], out["x"], out["p"] = np.rint(t0 + frac * dt), pix // WIDTH, pix % WIDTH, sign[group] > 0
        events = [out, self._shot_noise(e, lp_all, t0, dt)] if p.shot_noise_hz > 0 else [out]
        self.lp, self.t = lp_all, float(t1_us)
        return np.concatenate(events)

    def _shot_noise(self, e, lp1, t0, dt):
        p, n_pix = self.p, len(e)
        pix = self.rng.integers(0, n_pix, self.rng.poisson(p.shot_noise_hz * n_pix * dt * 1e-6))
        brightness = np.clip(e[pix] / p.shot_white, 0.0, 1.0)
        pix = np.unique(pix[self.rng.random(len(pix)) < 1.0 - 0.75 * brightness])
        t = np.rint(t0 + self.rng.random(len(pix)) * dt)
        on = self.rng.random(len(pix)) < 0.5
        self.base[pix], self.last_t[pix] = lp1[pix], t
        out = np.empty(len(pix), EVENT_DTYPE)
        out["t"], out["y"], out["x"], out["p"] = t, pix // WIDTH, pix % WIDTH, on
        return out


@pytest.mark.parametrize(("condition", "dtype"), [("day", np.float32), ("night", np.float32), ("evening", float)])
def test_dvs_kernels_equal_the_array_code(condition, dtype):
    """Full bandwidth by day, clipped and repeated exponents and shot noise at night, a float64 irradiance (as
    calibrate feeds)."""
    params = load_condition(condition).dvs
    rng = np.random.default_rng(3)
    light = 2.0 if condition == "day" else 0.01  # by day no pixel below full bandwidth
    scene = (light * rng.uniform(0.05, 1.0, (HEIGHT, WIDTH))).astype(dtype)
    scene[:100] = scene[:100, :1]  # rows of one value, as the sky
    sensors = [cls(params, np.random.default_rng(9), scene, 0.0) for cls in (DvsSensor, NumpyDvs)]
    t = 0.0
    for k in range(6):
        t += 6250.0 + 1000.0 * k
        frame = (scene * rng.uniform(0.7, 1.4, scene.shape)).astype(dtype)
        ours, theirs = (s.step(frame, t) for s in sensors)
        np.testing.assert_array_equal(ours, theirs)
        for name in ("lp", "base", "last_t"):
            np.testing.assert_array_equal(getattr(sensors[0], name), getattr(sensors[1], name))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_aps_kernel_equals_the_array_code(dtype):
    params = load_condition("evening").aps
    irradiance = np.random.default_rng(4).uniform(0, 0.02, (HEIGHT, WIDTH)).astype(dtype)
    ours, theirs = ApsSensor(params, np.random.default_rng(1)), ApsSensor(params, np.random.default_rng(1))
    for _ in range(3):
        t = theirs.exposure_us * 1e-6
        electrons = (irradiance * (params.sensitivity * t) + params.dark_current * t) * theirs.gain
        noise_sigma = np.sqrt(electrons + theirs.read_noise**2)
        electrons = electrons + noise_sigma * theirs.rng.standard_normal(electrons.shape, np.float32)
        levels = (1 << params.adc_bits) - 1
        code = np.clip(np.rint(electrons * (levels / params.full_well)), 0, levels)
        expected = (code.astype(np.uint16) << (16 - params.adc_bits)).astype(np.uint16)
        ratio = (params.target / max(float(code.mean()) / levels, 1e-4)) ** params.ae_rate
        exposure = np.clip(theirs.exposure_us * ratio, params.exposure_min_us, theirs.max_exposure_us)
        theirs.exposure_us = float(exposure)
        np.testing.assert_array_equal(ours.read(irradiance), expected)
        assert ours.exposure_us == theirs.exposure_us


def test_weighted_sum_and_time_sort_equal_the_array_code():
    rng = np.random.default_rng(6)
    images = [rng.uniform(0, 2, (HEIGHT, WIDTH)).astype(np.float32) for _ in range(3)]
    weights = rng.dirichlet(np.ones(3))
    mean = np.empty((HEIGHT, WIDTH))
    for k, (w, image) in enumerate(zip(weights, images, strict=True)):
        _add_weighted(mean, w, image, k == 0)
    np.testing.assert_array_equal(mean, sum(w * image for w, image in zip(weights, images, strict=True)))
    events = np.zeros(5000, EVENT_DTYPE)
    events["t"] = 1_000_000 + rng.integers(0, 6250, len(events))  # many ties: the order among them must hold
    events["x"] = np.arange(len(events)) % WIDTH
    ordered = _time_sorted(events)
    np.testing.assert_array_equal(ordered, events[np.argsort(events["t"], kind="stable")])
    assert _in_time_order(ordered) and not _in_time_order(events)
