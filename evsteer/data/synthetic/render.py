"""Pseudo-3D renderer of the irradiance a forward DAVIS346 camera sees from the car.

Flat ground, camera with pitch only: every image row below the horizon looks at one forward distance
``z = h / tan(angle below the horizon)``, so the road (centre offset and arc length per row, from the centre line
transformed into the car frame), its textures, markings and light maps are per-pixel array lookups. Textures
come from a rip-map (separate box-filter levels along and across the road) picked per row from the pixel's
ground footprint, which keeps distant asphalt from aliasing into spurious events. Roadside objects are
camera-facing billboards painted far to near with anti-aliased left/right edges. The sun's veiling glare and
its reflection on the road are sprites that slide sideways with the car's heading. Output is linear irradiance
in relative units (diffuse daylight on a white surface = 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evsteer.common import SENSOR_HEIGHT as HEIGHT
from evsteer.common import SENSOR_WIDTH as WIDTH
from evsteer.data.synthetic.road import DS, OBJECT_KINDS, Road
from evsteer.data.synthetic.traffic import Billboards

Z_MAX = 250.0  # m, farthest ground distance rendered
OBJECT_Z_MAX = 130.0  # m, farthest roadside object drawn
TEX_CELL = 0.08  # m, finest texture cell
TEX_LEVELS = 8
TEX_A, TEX_R = 1024, 256  # texture size (cells) along and across the road, powers of two
LIGHT_CELL = 0.25  # m, light-map cell
LIGHT_HALF = 24.0  # m, light map covers this far either side of the centre line
ASPHALT, VERGE, MARKING = 0.11, 0.20, 0.75  # mean albedos
ASPHALT_TEX, VERGE_TEX = 0.08, 0.15  # relative texture contrast (std) at texture = 1
LINE, DASH, DASH_PERIOD = 0.15, 3.0, 12.0  # m: marking width, centre-line dash length and period
HEADLAMP_DAY, HEADLAMP_NIGHT, TAIL_LAMP = 2.0, 30.0, 0.3  # radiance of car lamps seen by the camera
SUN_RADIUS_DEG, GLARE_CORE_DEG = 0.27, 0.5  # the sun's angular radius; the halo's flat core
BOARD_FIELDS = ("x", "y", "width", "height", "albedo", "kind")


@dataclass(frozen=True)
class CameraParams:
    hfov_deg: float = 66.0
    height: float = 1.25  # m above the ground
    pitch_deg: float = 3.0  # down


@dataclass
class Light:
    """Lighting of one condition, in relative irradiance units (diffuse daylight = 1); see conf/synth/condition."""

    ambient: float
    sky: float
    sun: float
    sun_azimuth_deg: float
    sun_elevation_deg: float
    sun_radiance: float
    glare: float
    veil: float
    specular: float
    shadow: float
    headlights: float
    lamp_spacing: float
    lamp: float
    lamp_head: float
    windows: float
    visibility: float


def _ripmap(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Zero-mean unit-std asphalt-like texture (octaves of noise) and its box-filtered levels, flattened.

    Returns (flat texture, offsets[la, lr], along size[la], across size[lr]).
    """
    base = np.zeros((TEX_A, TEX_R), np.float64)
    for octave, weight in enumerate((1.0, 0.8, 0.7, 0.6, 0.6, 0.5)):
        f = 1 << octave
        noise = rng.standard_normal((TEX_A // f, TEX_R // f))
        base += weight * np.repeat(np.repeat(noise, f, 0), f, 1)
    base = (base - base.mean()) / base.std()
    levels, offsets, n = [], np.zeros((TEX_LEVELS, TEX_LEVELS), np.int64), 0
    for la in range(TEX_LEVELS):
        along = base.reshape(TEX_A >> la, 1 << la, TEX_R).mean(1)
        for lr in range(TEX_LEVELS):
            level = along.reshape(TEX_A >> la, TEX_R >> lr, 1 << lr).mean(2)
            offsets[la, lr] = n
            n += level.size
            levels.append(level.ravel())
    sizes_a = np.array([TEX_A >> la for la in range(TEX_LEVELS)])
    sizes_r = np.array([TEX_R >> lr for lr in range(TEX_LEVELS)])
    return np.concatenate(levels).astype(np.float32), offsets, sizes_a, sizes_r


def _level(footprint: np.ndarray) -> np.ndarray:
    return np.clip(np.floor(np.log2(np.maximum(footprint, 1e-9) / TEX_CELL) + 0.5), 0, TEX_LEVELS - 1).astype(np.int64)


def shift_rows(image: np.ndarray, rows: float) -> np.ndarray:
    """``image`` moved down by ``rows`` (fractional, linear interpolation; the edge rows repeat): a small pitch of
    the camera, which turns all rays by the same angle, moves the whole image by ``fx tan(angle)`` rows."""
    source = np.clip(np.arange(image.shape[0]) - rows, 0, image.shape[0] - 1)
    low = np.floor(source).astype(np.intp)
    high = np.minimum(low + 1, image.shape[0] - 1)
    frac = (source - low).astype(np.float32)[:, None]
    return image[low] * (1 - frac) + image[high] * frac


class Renderer:
    """Renders irradiance images (float32, HEIGHT x WIDTH) of one road under one light."""

    def __init__(
        self,
        road: Road,
        light: Light,
        rng: np.random.Generator,
        texture: float = 1.0,
        camera: CameraParams = CameraParams(),
    ):
        self.road, self.light, self.camera = road, light, camera
        self.texture = texture
        self.fx = (WIDTH / 2) / np.tan(np.radians(camera.hfov_deg) / 2)
        self.cx, self.cy = (WIDTH - 1) / 2, (HEIGHT - 1) / 2
        pitch = np.radians(camera.pitch_deg)
        self.v_horizon = self.cy - self.fx * np.tan(pitch)
        rows = np.arange(HEIGHT)
        below = pitch + np.arctan((rows - self.cy) / self.fx)  # ray angle below the horizon
        z = camera.height / np.tan(np.maximum(below, 1e-6))
        self.ground_rows = np.flatnonzero((below > 0) & (z < Z_MAX))
        self.g0 = int(self.ground_rows[0])
        z = z[self.ground_rows]
        self.z = z
        dangle = 1.0 / self.fx
        footprint_along = camera.height / np.sin(below[self.ground_rows]) ** 2 * dangle
        self.width_px = z / self.fx  # lateral ground size of one pixel, m
        self.xz = (((np.arange(WIDTH) - self.cx) / self.fx)[None, :] * z[:, None]).astype(np.float32)  # + = right
        self.haze = np.exp(-z / light.visibility).astype(np.float32)[:, None]
        self.footprint_along = footprint_along
        tex, offsets, sizes_a, sizes_r = _ripmap(rng)
        self.tex = tex
        la, lr = _level(footprint_along), _level(self.width_px)
        self.tex_off = offsets[la, lr][:, None]
        self.tex_inv_a = (1.0 / (TEX_CELL * (1 << la)))[:, None]
        self.tex_inv_r = (1.0 / (TEX_CELL * (1 << lr))).astype(np.float32)[:, None]
        self.tex_mask_a = (sizes_a[la] - 1)[:, None]
        self.tex_mask_r = (sizes_r[lr] - 1).astype(np.int32)[:, None]
        self.tex_stride = sizes_r[lr][:, None]
        self.inv_width_px = (1.0 / self.width_px).astype(np.float32)[:, None]
        self.line_reach = ((LINE + self.width_px) / 2).astype(np.float32)[
            :, None
        ]  # |offset| where a line starts to cover
        self.line_cap = np.minimum(1.0, LINE / self.width_px).astype(np.float32)[:, None]
        self.half_road = np.float32(road.lane_width + 0.6)
        self._light_map()
        self._sky_and_sprites()
        self.hazy_sky = self.sky[self.g0 :] * (1 - self.haze)
        obj_rng = np.random.default_rng(rng.integers(2**63))
        self.obj_phase = obj_rng.uniform(0, 1, len(road.obj_s))
        self.obj_lit = obj_rng.uniform(0, 1, len(road.obj_s))
        self.roadside = Billboards(
            road.obj_x, road.obj_y, road.obj_width, road.obj_height, road.obj_albedo, road.obj_kind
        )

    # ------------------------------------------------------------------ static parts
    def _light_map(self) -> None:
        """Irradiance on the ground that is fixed to the world: ambient + sun with tree/pole shadows + lamp pools."""
        road, light = self.road, self.light
        n_a = int(road.s[-1] / LIGHT_CELL) + 1
        n_r = int(2 * LIGHT_HALF / LIGHT_CELL)
        a = (np.arange(n_a) * LIGHT_CELL)[:, None]
        r = (np.arange(n_r) * LIGHT_CELL - LIGHT_HALF)[None, :]  # + = right of the centre line
        lm = np.full((n_a, n_r), light.ambient + light.sun, np.float32)
        if light.sun > 0 and light.shadow > 0:
            # shadows of trees and poles: the object's footprint stretched away from the sun, across the road
            tan_el = np.tan(np.radians(max(light.sun_elevation_deg, 2.0)))
            az = np.radians(light.sun_azimuth_deg)
            for s_o, lat, w, h, kind in zip(
                road.obj_s, road.obj_lat, road.obj_width, road.obj_height, road.obj_kind, strict=True
            ):
                if OBJECT_KINDS[kind] not in ("tree", "pole", "building", "lamp"):
                    continue
                length = h / tan_el
                # shadow points away from the sun; along-road component -cos(az), across (+right) component sin(az)
                da, dr = -np.cos(az), np.sin(az)
                steps = np.linspace(0, length, max(2, int(length / LIGHT_CELL)))
                sa = (s_o + steps * da) / LIGHT_CELL
                sr = (-lat + steps * dr + LIGHT_HALF) / LIGHT_CELL
                half = max(1, int(w / 2 / LIGHT_CELL))
                for off in range(-half, half + 1):
                    ia, ir = (sa + off).astype(int), sr.astype(int)
                    ok = (ia >= 0) & (ia < n_a) & (ir >= 0) & (ir < n_r)
                    lm[ia[ok], ir[ok]] = light.ambient + light.sun * (1 - light.shadow)
        if light.lamp > 0:
            lamps = np.flatnonzero(road.obj_kind == OBJECT_KINDS.index("lamp"))
            for i in lamps:
                ia = int(road.obj_s[i] / LIGHT_CELL)
                span = slice(max(ia - 160, 0), min(ia + 160, n_a))
                d2 = (a[span] - road.obj_s[i]) ** 2 + (r + road.obj_lat[i]) ** 2
                h = road.obj_height[i]
                lm[span] += (light.lamp * h**3 / (d2 + h * h) ** 1.5).astype(np.float32)
        self.light_map = lm.ravel()
        self.light_shape = (n_a, n_r)
        self.uniform_light = bool(np.all(self.light_map == self.light_map[0]))

    def _sky_and_sprites(self) -> None:
        light, fx = self.light, self.fx
        rows = np.arange(HEIGHT)[:, None]
        above = np.clip((self.v_horizon - rows) / fx, 0, None)
        self.sky = np.broadcast_to(
            (light.sky * (1.0 - 0.5 * np.tanh(3 * above))).astype(np.float32), (HEIGHT, WIDTH)
        ).copy()
        # headlight beam: static in the image, on the ground rows (irradiance ~ 1/z^2, cone ~ 25 deg wide)
        xs = (np.arange(WIDTH) - self.cx) / fx
        z = self.z[:, None]
        beam = np.exp(-(((xs[None, :] - 0.05) / 0.35) ** 2)) * np.exp(-np.clip(z - 60, 0, None) / 20)
        self.headlight = (light.headlights * 100.0 * beam / np.maximum(z, 4.0) ** 2).astype(np.float32)
        # sun sprites, three image widths wide so they can slide by the heading
        self.sun_row = self.v_horizon - fx * np.tan(np.radians(light.sun_elevation_deg))
        u = (np.arange(3 * WIDTH) - 1.5 * WIDTH)[None, :]
        d2 = (u**2 + (rows - self.sun_row) ** 2) / fx**2
        # the sun's disc (radius SUN_RADIUS_DEG), and the lens's veiling glare: a halo falling as 1 / angle^2 from
        # the sun (its glare spread function) plus stray light spread evenly over the whole image
        angle_deg = np.degrees(np.sqrt(d2))
        disc = np.clip((SUN_RADIUS_DEG - angle_deg) / np.degrees(1 / fx) + 0.5, 0.0, 1.0)  # anti-aliased edge
        self.glare_sprite = (
            light.sun_radiance * disc + light.glare / (angle_deg**2 + GLARE_CORE_DEG**2) + light.veil
        ).astype(np.float32)
        g = rows[self.ground_rows] - self.v_horizon
        lobe = np.exp(-((u / (0.12 * fx + 0.8 * g)) ** 2)) * np.exp(-g / (0.25 * fx))
        self.specular_sprite = (1.0 + light.specular * lobe).astype(np.float32)

    # ------------------------------------------------------------------ per render
    def _road_ahead(self, x: float, y: float, psi: float, station: float):
        """Per ground row: lateral centre offset (m, + = right), arc length, cos of the relative heading."""
        road = self.road
        i0 = int(road.index(station - 5.0))
        idx = np.arange(i0, min(i0 + int((Z_MAX + 20) / DS), len(road.s)), 2)
        dx, dy = road.x[idx] - x, road.y[idx] - y
        c, s = np.cos(psi), np.sin(psi)
        f = dx * c + dy * s
        lat = -(-dx * s + dy * c)  # + = right
        mono = f >= np.maximum.accumulate(f)
        f, lat, idx = f[mono], lat[mono], idx[mono]
        rel = np.cos(road.theta[idx] - psi)
        z = self.z
        centre = np.interp(z, f, lat)
        beyond = z > f[-1]
        centre[beyond] += 1e4  # the road has turned out of sight: plain verge
        return centre, np.interp(z, f, road.s[idx]), np.interp(z, f, rel)

    def render(
        self,
        x: float,
        y: float,
        psi: float,
        station: float,
        pitch_deg: float = 0.0,
        traffic: Billboards | None = None,
        road_mask: bool = False,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Irradiance image for the car at world pose (x, y, psi) nearest to road arc length ``station``, the body
        pitched ``pitch_deg`` (nose up) from rest by the suspension, with the other vehicles ``traffic``.

        ``road_mask=True`` also returns where the image shows the road surface (asphalt and markings that no object
        or vehicle hides): for measuring what the sensors make of the road."""
        light, road = self.light, self.road
        centre, along, cos_rel = self._road_ahead(x, y, psi, station)
        r = (self.xz - centre.astype(np.float32)[:, None]) * cos_rel.astype(np.float32)[:, None]  # + = right of centre
        a = along[:, None]
        # texture from the rip-map
        ia = (a * self.tex_inv_a).astype(np.int64) & self.tex_mask_a
        ir = np.floor(r * self.tex_inv_r).astype(np.int32) & self.tex_mask_r
        tex = self.tex[(self.tex_off + ia * self.tex_stride) + ir]
        # asphalt on the road, verge beside it; the edge between them anti-aliased over the pixel footprint
        inv_w = self.inv_width_px
        abs_r = np.abs(r)
        on_road = np.clip((self.half_road - abs_r) * inv_w + 0.5, 0.0, 1.0)
        k = np.float32(self.texture)
        albedo = np.maximum(
            (VERGE + on_road * (ASPHALT - VERGE)) * (1 + k * tex * (VERGE_TEX + on_road * (ASPHALT_TEX - VERGE_TEX))),
            0.01,
        )
        # markings: solid edge lines and a dashed centre line, coverage from the pixel footprint
        edge = np.clip((self.line_reach - np.abs(abs_r - road.lane_width)) * inv_w, 0.0, self.line_cap)
        lo, hi = along - self.footprint_along / 2, along + self.footprint_along / 2
        covered = (
            np.floor(hi / DASH_PERIOD) * DASH
            + np.minimum(hi % DASH_PERIOD, DASH)
            - np.floor(lo / DASH_PERIOD) * DASH
            - np.minimum(lo % DASH_PERIOD, DASH)
        )
        duty = (covered / self.footprint_along).astype(np.float32)[:, None]
        middle = np.clip((self.line_reach - abs_r) * inv_w, 0.0, self.line_cap) * duty
        albedo += (MARKING - albedo) * np.maximum(edge, middle)
        # light: world-fixed light map (sun, shadows, lamps) + headlights; sun reflection lobe
        if self.uniform_light:
            irradiance = self.light_map[0]
        else:
            n_a, n_r = self.light_shape
            la = np.clip((a / LIGHT_CELL).astype(np.int64), 0, n_a - 1) * n_r
            lr = np.clip(((r + np.float32(LIGHT_HALF)) * np.float32(1 / LIGHT_CELL)).astype(np.int32), 0, n_r - 1)
            irradiance = self.light_map[la + lr]
        if light.headlights > 0:
            irradiance = irradiance + self.headlight
        ground = albedo * irradiance
        sprite = None
        if light.sun > 0:
            az = float(np.angle(np.exp(1j * (np.radians(light.sun_azimuth_deg) + road.theta[0] - psi))))  # + = left
            if abs(az) < np.radians(80):
                u_sun = self.cx - self.fx * np.tan(az)
                start = int(np.clip(round(1.5 * WIDTH - u_sun), 0, 2 * WIDTH))
                sprite = slice(start, start + WIDTH)
                ground *= self.specular_sprite[:, sprite]
        image = self.sky.copy()
        image[self.g0 :] = ground * self.haze + self.hazy_sky
        bare = image[self.g0 :].copy() if road_mask else None
        self._paint_objects(image, x, y, psi, Billboards.empty() if traffic is None else traffic)
        if road_mask:
            mask = np.zeros((HEIGHT, WIDTH), np.float32)
            mask[self.g0 :] = (on_road > 0.5) & (image[self.g0 :] == bare)
        if sprite is not None:
            image += self.glare_sprite[:, sprite]
        rows = self.fx * np.tan(np.radians(pitch_deg))
        if pitch_deg:
            image = shift_rows(image, rows)
        if not road_mask:
            return image
        return image, (shift_rows(mask, rows) if pitch_deg else mask) > 0.5

    def _paint_objects(self, image: np.ndarray, x: float, y: float, psi: float, traffic: Billboards) -> None:
        """Paint the roadside objects and the traffic far to near, so nearer ones occlude farther ones."""
        boards = self.roadside
        every = Billboards(*(np.r_[getattr(boards, f), getattr(traffic, f)] for f in BOARD_FIELDS))
        phase = np.r_[self.obj_phase, np.zeros(len(traffic.x))]
        lit_windows = np.r_[self.obj_lit < 0.5, np.zeros(len(traffic.x), bool)]
        light, fx = self.light, self.fx
        c, s = np.cos(psi), np.sin(psi)
        dx, dy = every.x - x, every.y - y
        f = dx * c + dy * s
        right = dx * s - dy * c
        u_mid = self.cx + fx * right / np.maximum(f, 1e-3)
        half_w = fx * every.width / 2 / np.maximum(f, 1e-3)
        in_view = (f > np.maximum(2.0, 0.7 * every.width)) & (f < OBJECT_Z_MAX)  # closer, a billboard is edge-on
        visible = np.flatnonzero(in_view & (u_mid + half_w > 0) & (u_mid - half_w < WIDTH))
        h_cam = self.camera.height
        night = light.headlights > 0
        for i in visible[np.argsort(-f[visible])]:
            fi = f[i]
            u0, u1 = u_mid[i] - half_w[i], u_mid[i] + half_w[i]
            v1 = self.v_horizon + fx * h_cam / fi
            v0 = self.v_horizon - fx * (every.height[i] - h_cam) / fi
            r0, r1 = max(int(v0), 0), min(int(np.ceil(v1)), HEIGHT)
            c0, c1 = max(int(np.floor(u0)), 0), min(int(np.ceil(u1)), WIDTH)
            if r1 <= r0 or c1 <= c0:
                continue
            lit = light.ambient + light.sun * 0.6
            if night and abs(right[i]) < 0.4 * fi:
                lit += light.headlights * 100.0 / max(fi, 4.0) ** 2
            kind = OBJECT_KINDS[every.kind[i]]
            value = np.full((r1 - r0, c1 - c0), every.albedo[i] * lit, np.float32)
            rows = ((np.arange(r0, r1) - v0) / (v1 - v0))[:, None]  # 0 at the top, 1 at the ground
            cols = ((np.arange(c0, c1) + 0.5 - u0) / (u1 - u0))[None, :]
            if kind == "building":
                windows = ((rows * every.height[i] / 3.0) % 1 < 0.5) & (
                    (cols * every.width[i] / 2.5 + phase[i]) % 1 < 0.45
                )
                windows &= rows < 0.85
                value[windows] = 0.08 * lit + light.windows * lit_windows[i]
            elif kind == "tree":
                trunk = (rows > 0.6) & (np.abs(cols - 0.5) > 0.1)
                value *= 0.7 + 0.6 * ((rows * 7 + cols * 5 + phase[i]) % 1)
                value[trunk] = image[r0:r1, c0:c1][trunk]
            elif kind == "lamp":
                value[np.broadcast_to(rows < 0.06, value.shape)] = light.lamp_head + every.albedo[i] * lit
            elif kind == "fence":  # panels with gaps that show what is behind
                gaps = np.broadcast_to((rows > 0.12) & (rows < 0.9) & ((cols * 10) % 1 > 0.25), value.shape)
                value[gaps] = image[r0:r1, c0:c1][gaps]
            elif kind.startswith("car"):
                self._paint_car(value, rows, cols, kind, lit)
            haze = np.exp(-fi / light.visibility)
            value = value * haze + image[r0:r1, c0:c1] * (1 - haze)
            cover = np.clip(np.minimum(np.arange(c0, c1) + 1, u1) - np.maximum(np.arange(c0, c1), u0), 0, 1)
            region = image[r0:r1, c0:c1]
            region += (value - region) * cover[None, :].astype(np.float32)

    def _paint_car(self, value: np.ndarray, rows: np.ndarray, cols: np.ndarray, kind: str, lit: float) -> None:
        """A car seen from behind or from the front: dark glass above, the shadow and wheels below, its lamps (tail
        lamps of the car ahead, headlamps of oncoming ones: running lights by day, full beams at night)."""
        glass = (rows > 0.06) & (rows < 0.38) & (np.abs(cols - 0.5) < 0.42)
        value[np.broadcast_to(glass, value.shape)] = 0.04 * lit
        value[np.broadcast_to(rows > 0.82, value.shape)] = 0.02 * lit
        lamps = (rows > 0.5) & (rows < 0.64) & (np.abs(np.abs(cols - 0.5) - 0.36) < 0.09)
        lamps = np.broadcast_to(lamps, value.shape)
        night = self.light.headlights > 0
        if kind == "car_oncoming":
            value[lamps] += HEADLAMP_NIGHT if night else HEADLAMP_DAY
        elif night:
            value[lamps] += TAIL_LAMP
