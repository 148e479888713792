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
from numba import njit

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
# the NumPy float32 arithmetic of the ground turned Python floats into float32 (NEP 50); the kernel uses these
F_ZERO, F_HALF, F_ONE, F_FLOOR = np.float32(0.0), np.float32(0.5), np.float32(1.0), np.float32(0.01)
F_VERGE, F_ASPHALT_MINUS_VERGE = np.float32(VERGE), np.float32(ASPHALT - VERGE)
F_VERGE_TEX, F_TEX_DIFF, F_MARKING = np.float32(VERGE_TEX), np.float32(ASPHALT_TEX - VERGE_TEX), np.float32(MARKING)
F_LIGHT_HALF, F_INV_LIGHT_CELL = np.float32(LIGHT_HALF), np.float32(1 / LIGHT_CELL)
TREE, BUILDING, LAMP, FENCE, CAR, ONCOMING = (
    OBJECT_KINDS.index(k) for k in ("tree", "building", "lamp", "fence", "car", "car_oncoming")
)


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
    low, high, frac = _row_sources(image.shape[0], rows)
    frac = frac[:, None]
    return image[low] * (1 - frac) + image[high] * frac


def _row_sources(n: int, rows: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each of ``n`` rows moved down by ``rows``: the source rows below and above (edges repeat) and the float32
    weight of the one above."""
    source = np.clip(np.arange(n) - rows, 0, n - 1)
    low = np.floor(source).astype(np.intp)
    return low, np.minimum(low + 1, n - 1), (source - low).astype(np.float32)


def _glare_and_shift(image: np.ndarray, glare: np.ndarray, start: int, rows: float) -> np.ndarray:
    """``shift_rows(image + glare[:, start : start + WIDTH], rows)`` (no glare for ``start`` < 0) in one pass."""
    out = np.empty_like(image)
    _shift_rows(image, glare, start, *_row_sources(image.shape[0], rows), out)
    return out


@njit(cache=True, nogil=True)
def _shift_rows(image, glare, start, low, high, frac, out):
    """``shift_rows``'s interpolation of the glared image (float32, its operations in its order) into ``out``."""
    for i in range(out.shape[0]):
        f, keep = frac[i], F_ONE - frac[i]
        lo, hi = low[i], high[i]
        for j in range(out.shape[1]):
            below, above = image[lo, j], image[hi, j]
            if start >= 0:
                below += glare[lo, start + j]
                above += glare[hi, start + j]
            out[i, j] = below * keep + above * f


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
        self.haze = np.exp(-z / light.visibility).astype(np.float32)  # per ground row, as what follows
        self.footprint_along = footprint_along
        tex, offsets, sizes_a, sizes_r = _ripmap(rng)
        self.tex = tex
        la, lr = _level(footprint_along), _level(self.width_px)
        self.tex_off = offsets[la, lr]
        self.tex_inv_a = 1.0 / (TEX_CELL * (1 << la))
        self.tex_inv_r = (1.0 / (TEX_CELL * (1 << lr))).astype(np.float32)
        self.tex_mask_a = sizes_a[la] - 1
        self.tex_mask_r = (sizes_r[lr] - 1).astype(np.int32)
        self.tex_stride = sizes_r[lr]
        self.inv_width_px = (1.0 / self.width_px).astype(np.float32)
        self.line_reach = ((LINE + self.width_px) / 2).astype(np.float32)  # |offset| where a line starts to cover
        self.line_cap = np.minimum(1.0, LINE / self.width_px).astype(np.float32)
        self.half_road = np.float32(road.lane_width + 0.6)
        self._light_map()
        self._sky_and_sprites()
        self.hazy_sky = self.sky[self.g0 :] * (1 - self.haze[:, None])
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
        lo, hi = along - self.footprint_along / 2, along + self.footprint_along / 2
        covered = (
            np.floor(hi / DASH_PERIOD) * DASH
            + np.minimum(hi % DASH_PERIOD, DASH)
            - np.floor(lo / DASH_PERIOD) * DASH
            - np.minimum(lo % DASH_PERIOD, DASH)
        )
        duty = (covered / self.footprint_along).astype(np.float32)  # of the dashed centre line in a row
        n_a, n_r = self.light_shape
        sprite = None
        if light.sun > 0:
            az = float(np.angle(np.exp(1j * (np.radians(light.sun_azimuth_deg) + road.theta[0] - psi))))  # + = left
            if abs(az) < np.radians(80):
                u_sun = self.cx - self.fx * np.tan(az)
                start = int(np.clip(round(1.5 * WIDTH - u_sun), 0, 2 * WIDTH))
                sprite = slice(start, start + WIDTH)
        image = self.sky.copy()
        on_road = np.empty(self.xz.shape, np.float32)
        _ground(
            image[self.g0 :],
            on_road,
            self.xz,
            centre.astype(np.float32),
            cos_rel.astype(np.float32),
            self.tex_off + ((along * self.tex_inv_a).astype(np.int64) & self.tex_mask_a) * self.tex_stride,
            self.tex_inv_r,
            self.tex_mask_r,
            self.tex,
            self.inv_width_px,
            self.half_road,
            np.float32(self.texture),
            np.float32(road.lane_width),
            self.line_reach,
            self.line_cap,
            duty,
            np.clip((along / LIGHT_CELL).astype(np.int64), 0, n_a - 1) * n_r,
            n_r,
            self.light_map,
            self.uniform_light,
            self.headlight,
            light.headlights > 0,
            self.specular_sprite,
            -1 if sprite is None else sprite.start,
            self.haze,
            self.hazy_sky,
        )
        bare = image[self.g0 :].copy() if road_mask else None
        self._paint_objects(image, x, y, psi, Billboards.empty() if traffic is None else traffic)
        if road_mask:
            mask = np.zeros((HEIGHT, WIDTH), np.float32)
            mask[self.g0 :] = (on_road > 0.5) & (image[self.g0 :] == bare)
        rows = self.fx * np.tan(np.radians(pitch_deg))
        if pitch_deg:
            image = _glare_and_shift(image, self.glare_sprite, -1 if sprite is None else sprite.start, rows)
        elif sprite is not None:
            image += self.glare_sprite[:, sprite]
        if not road_mask:
            return image
        return image, (shift_rows(mask, rows) if pitch_deg else mask) > 0.5

    def _paint_objects(self, image: np.ndarray, x: float, y: float, psi: float, traffic: Billboards) -> None:
        """Paint the roadside objects and the traffic far to near, so nearer ones occlude farther ones.

        The per-object scalars are worked out here with NumPy (the same expressions as per object, ``** 2`` and
        ``exp`` included), the pixels by ``_paint_boards`` in one pass per board: a few dozen boards of a few
        hundred pixels each cost more in NumPy call overhead than in arithmetic."""
        boards, n_traffic = self.roadside, len(traffic.x)
        every = Billboards(*(np.concatenate((getattr(boards, f), getattr(traffic, f))) for f in BOARD_FIELDS))
        phase = np.concatenate((self.obj_phase, np.zeros(n_traffic)))
        lit_windows = np.concatenate((self.obj_lit < 0.5, np.zeros(n_traffic, bool)))
        light, fx = self.light, self.fx
        c, s = np.cos(psi), np.sin(psi)
        dx, dy = every.x - x, every.y - y
        f = dx * c + dy * s
        right = dx * s - dy * c
        u_mid = self.cx + fx * right / np.maximum(f, 1e-3)
        half_w = fx * every.width / 2 / np.maximum(f, 1e-3)
        in_view = (f > np.maximum(2.0, 0.7 * every.width)) & (f < OBJECT_Z_MAX)  # closer, a billboard is edge-on
        visible = np.flatnonzero(in_view & (u_mid + half_w > 0) & (u_mid - half_w < WIDTH))
        order = visible[np.argsort(-f[visible])]
        h_cam = self.camera.height
        night = light.headlights > 0
        fi = f[order]
        lit = np.full(len(order), light.ambient + light.sun * 0.6)
        if night:
            for j in np.flatnonzero(np.abs(right[order]) < 0.4 * fi):
                lit[j] += light.headlights * 100.0 / max(fi[j], 4.0) ** 2  # a scalar power, as NumPy's differs
        albedo = every.albedo[order]
        _paint_boards(
            image,
            u_mid[order] - half_w[order],
            u_mid[order] + half_w[order],
            self.v_horizon - fx * (every.height[order] - h_cam) / fi,
            self.v_horizon + fx * h_cam / fi,
            every.kind[order],
            albedo,
            lit,
            every.width[order],
            every.height[order],
            phase[order],
            0.08 * lit + light.windows * lit_windows[order],
            np.exp(-fi / light.visibility),
            light.lamp_head,
            _lamp_gain(night),
        )


@njit(cache=True, nogil=True)
def _ground(
    out,
    on_road,
    xz,
    centre,
    cos_rel,
    tex_row,
    tex_inv_r,
    tex_mask_r,
    tex,
    inv_w,
    half_road,
    texture,
    lane_width,
    line_reach,
    line_cap,
    duty,
    light_row,
    n_r,
    light_map,
    uniform_light,
    headlight,
    headlights,
    specular,
    sprite_start,
    haze,
    hazy_sky,
):
    """The ground rows from the per-row road geometry (``Renderer.render`` has the meaning): rip-map texture,
    asphalt and verge, edge lines and the dashed centre line, the light map, headlights and the sun's reflection,
    haze; also ``on_road`` (the road's cover per pixel). All float32 as in the NumPy expressions it replaced (the
    ``F_`` constants), in their order, so the pixels are bit for bit the same. Row by row in passes that keep the
    table look-ups apart from the arithmetic, which then vectorises (three times faster than one loop)."""
    rows, cols = xz.shape
    r, index, value = np.empty(cols, np.float32), np.empty(cols, np.int64), np.empty(cols, np.float32)
    for g in range(rows):
        row_tex, inv_r, mask_r, c, cos = tex_row[g], tex_inv_r[g], tex_mask_r[g], centre[g], cos_rel[g]
        w, reach, cap, dashes = inv_w[g], line_reach[g], line_cap[g], duty[g]
        albedo, road = out[g], on_road[g]
        for j in range(cols):
            r[j] = (xz[g, j] - c) * cos  # + = right of centre
            index[j] = row_tex + (np.int32(np.floor(r[j] * inv_r)) & mask_r)
        for j in range(cols):
            value[j] = tex[index[j]]
        for j in range(cols):
            abs_r = abs(r[j])
            cover = _clip((half_road - abs_r) * w + F_HALF, F_ZERO, F_ONE)
            road[j] = cover
            a = (F_VERGE + cover * F_ASPHALT_MINUS_VERGE) * (
                F_ONE + texture * value[j] * (F_VERGE_TEX + cover * F_TEX_DIFF)
            )
            a = a if a > F_FLOOR else F_FLOOR
            edge = _clip((reach - abs(abs_r - lane_width)) * w, F_ZERO, cap)
            middle = _clip((reach - abs_r) * w, F_ZERO, cap) * dashes
            albedo[j] = a + (F_MARKING - a) * (edge if edge > middle else middle)
        if uniform_light:
            value[:] = light_map[0]
        else:
            for j in range(cols):
                index[j] = light_row[g] + _clip(np.int32((r[j] + F_LIGHT_HALF) * F_INV_LIGHT_CELL), 0, n_r - 1)
            for j in range(cols):
                value[j] = light_map[index[j]]
        if headlights:
            for j in range(cols):
                value[j] = value[j] + headlight[g, j]
        for j in range(cols):
            ground = albedo[j] * value[j]
            if sprite_start >= 0:
                ground *= specular[g, sprite_start + j]
            albedo[j] = ground * haze[g] + hazy_sky[g, j]


@njit(inline="always")
def _clip(x, lo, hi):
    """``np.clip`` for the values here (no NaN; a bound or x where they are equal, the same number)."""
    x = x if x > lo else lo
    return x if x < hi else hi


def _lamp_gain(night: bool) -> tuple[np.float32, np.float32]:
    """What the lamps of a car add, float32 as NumPy adds a Python float to float32: those of oncoming cars
    (headlamps: running lights by day, full beams at night) and of the others (tail lamps, lit at night only)."""
    return np.float32(HEADLAMP_NIGHT if night else HEADLAMP_DAY), np.float32(TAIL_LAMP if night else 0.0)


@njit(cache=True, nogil=True)
def _paint_boards(
    image, u0s, u1s, v0s, v1s, kinds, albedos, lits, widths, heights, phases, window_values, hazes, lamp_head, gains
):
    """Paint billboards far to near into ``image`` (float32): per board its kind's pattern (see ``OBJECT_KINDS``),
    haze toward what is behind, anti-aliased left and right edges. float64 where the NumPy version was, float32
    where it stored, so the pixels are bit for bit the same."""
    height, width = image.shape
    oncoming_gain, car_gain = gains
    for j in range(len(kinds)):
        u0, u1, v0, v1 = u0s[j], u1s[j], v0s[j], v1s[j]
        r0, r1 = max(int(v0), 0), min(int(np.ceil(v1)), height)
        c0, c1 = max(int(np.floor(u0)), 0), min(int(np.ceil(u1)), width)
        if r1 <= r0 or c1 <= c0:
            continue
        kind, lit, phase, haze = kinds[j], lits[j], phases[j], hazes[j]
        base = np.float32(albedos[j] * lit)
        window = np.float32(window_values[j])
        lamp = np.float32(lamp_head + albedos[j] * lit)
        glass, bottom = np.float32(0.04 * lit), np.float32(0.02 * lit)
        gain = oncoming_gain if kind == ONCOMING else car_gain
        for r in range(r0, r1):
            row = (r - v0) / (v1 - v0)  # 0 at the top, 1 at the ground
            for c in range(c0, c1):
                col = (c + 0.5 - u0) / (u1 - u0)
                behind = image[r, c]
                value = base
                if kind == BUILDING:
                    if (row * heights[j] / 3.0) % 1 < 0.5 and (col * widths[j] / 2.5 + phase) % 1 < 0.45:
                        if row < 0.85:
                            value = window
                elif kind == TREE:
                    if row > 0.6 and abs(col - 0.5) > 0.1:
                        value = behind
                    else:
                        value = np.float32(np.float64(base) * (0.7 + 0.6 * ((row * 7 + col * 5 + phase) % 1)))
                elif kind == LAMP:
                    if row < 0.06:
                        value = lamp
                elif kind == FENCE:  # panels with gaps that show what is behind
                    if row > 0.12 and row < 0.9 and (col * 10) % 1 > 0.25:
                        value = behind
                elif kind >= CAR:  # parked, ahead, oncoming: glass above, shadow and wheels below, lamps
                    if row > 0.06 and row < 0.38 and abs(col - 0.5) < 0.42:
                        value = glass
                    elif row > 0.82:
                        value = bottom
                    elif row > 0.5 and row < 0.64 and abs(abs(col - 0.5) - 0.36) < 0.09:
                        value = base + gain
                mixed = np.float64(value) * haze + np.float64(behind) * (1 - haze)
                cover = np.float32(min(max(min(c + 1.0, u1) - max(np.float64(c), u0), 0.0), 1.0))
                image[r, c] = np.float32(behind + (mixed - behind) * np.float64(cover))
