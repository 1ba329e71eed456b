"""The Earth (``background.earth``), shaded analytically per written pixel (one Dr.Jit kernel).

The Earth is far (>= 200 km) and the target small, so it is not part of the Mitsuba scene: each
pixel's ray meets an exact sphere of the right angular size (:func:`earth_angular_radius`), and its
radiance comes from a procedural surface evaluated at that point and the sun direction. The target,
rendered with its coverage, is composited over it (both looks); the mask never sees the Earth.

Surface (seeded fractal value noise on the unit sphere, so detail continues down to the pixel):
continents and oceans from a 9-octave field, land colour from a 4-octave field and latitude, polar
ice, clouds from an 8-octave field. Light: Lambert with the sun (the day/night terminator follows
from the sun direction), Rayleigh-like blue haze that thickens with airmass toward the limb, and the
lit atmosphere glowing just outside the limb.

Convention:
    Directions are in the OpenCV camera frame. ``spin`` (3, 3) maps Earth-fixed to camera
    coordinates; pixel (col j, row i) covers [j, j + 1) x [i, i + 1) with its centre at j + 0.5.
"""

from __future__ import annotations

import math

import numpy as np

from mtlpose.geometry import Camera
from mtlpose.render.scene import kernel_threads

EARTH_RADIUS_KM = 6371.0
ATMOSPHERE_SCALE_KM = 25.0
"""Height scale of the limb glow (the visible layer of scattering air, a few scale heights)."""


def earth_angular_radius(altitude_km: float) -> float:
    """Angular radius of the Earth seen from ``altitude_km``, radians: asin(R / (R + h))."""
    return math.asin(EARTH_RADIUS_KM / (EARTH_RADIUS_KM + altitude_km))


class EarthRenderer:
    """Renders the Earth's radiance at one camera's resolution.

    Args:
        camera: the written camera (the Earth is shaded once per written pixel).
        altitude_km: orbit altitude above the surface (> 0).
        seed: surface seed (continents and clouds); the image's spin varies what is seen.
    """

    def __init__(self, camera: Camera, altitude_km: float, seed: int = 0) -> None:
        import drjit as dr
        import mitsuba as mi

        self.mi, self.dr = mi, dr
        self.camera, self.seed = camera, int(seed) & 0xFFFFFFFF
        self.distance = 1.0 + altitude_km / EARTH_RADIUS_KM  # Earth radii, centre to camera
        self.rho = earth_angular_radius(altitude_km)
        W, H = camera.width, camera.height
        j, i = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        # Principal point at the frame centre (mtlpose.geometry.Camera).
        d = np.stack([(j - W / 2) / camera.fx, (i - H / 2) / camera.fy, np.ones_like(j)], -1)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        self._d = [mi.Float(np.ascontiguousarray(d[..., k].ravel(), np.float32)) for k in range(3)]
        dr.eval(*self._d)
        # Angle per pixel at each pixel (the limb's anti-aliasing is 1 px wide wherever it runs).
        self._pix = mi.Float(np.ascontiguousarray((d[..., 2] ** 2 / camera.fx).ravel(), np.float32))
        dr.eval(self._pix)

    # -- noise ----------------------------------------------------------------------------------
    def _hash(self, ix, iy, iz, salt: int):
        mi = self.mi
        u = self.dr.reinterpret_array
        h = (
            u(mi.UInt32, ix) * 0x8DA6B343
            ^ u(mi.UInt32, iy) * 0xD8163841
            ^ u(mi.UInt32, iz) * 0xCB1AB31F
            ^ ((self.seed * 0x9E3779B9 + salt) & 0xFFFFFFFF)
        )
        h ^= h >> 16
        h *= 0x7FEB352D
        h ^= h >> 15
        h *= 0x846CA68B
        h ^= h >> 16
        return mi.Float(h >> 8) * (1.0 / (1 << 24))

    def _value_noise(self, x, y, z, salt: int):
        mi, dr = self.mi, self.dr
        fx, fy, fz = dr.floor(x), dr.floor(y), dr.floor(z)
        ix, iy, iz = mi.Int32(fx), mi.Int32(fy), mi.Int32(fz)
        tx, ty, tz = x - fx, y - fy, z - fz
        sx, sy, sz = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty), tz * tz * (3 - 2 * tz)

        def c(a, b, e):
            return self._hash(ix + a, iy + b, iz + e, salt)

        x00 = dr.lerp(c(0, 0, 0), c(1, 0, 0), sx)
        x10 = dr.lerp(c(0, 1, 0), c(1, 1, 0), sx)
        x01 = dr.lerp(c(0, 0, 1), c(1, 0, 1), sx)
        x11 = dr.lerp(c(0, 1, 1), c(1, 1, 1), sx)
        return dr.lerp(dr.lerp(x00, x10, sy), dr.lerp(x01, x11, sy), sz)

    def _fbm(self, p, freq: float, octaves: int, salt: int, gain: float = 0.5):
        """Fractal sum in [0, 1] (mean 0.5) of value noise, octaves at frequency x 2.03 each."""
        total, amp, norm = 0.0, 1.0, 0.0
        x, y, z = (c * freq for c in p)
        for o in range(octaves):
            # A fixed rotation-free offset per octave keeps the lattices of octaves unaligned.
            total = total + amp * self._value_noise(x + 17.3 * o, y - 31.7 * o, z + 7.1 * o, salt + o)
            norm += amp
            amp *= gain
            x, y, z = x * 2.03, y * 2.03, z * 2.03
        return total * (1.0 / norm)

    # -- shading --------------------------------------------------------------------------------
    def render(self, earth_dir, spin, to_sun, irradiance: float, return_cover: bool = False):
        """Radiance of the Earth (and its limb) behind an empty frame.

        Args:
            earth_dir: (3,) unit vector to the Earth's centre, camera frame.
            spin: (3, 3) Earth-fixed to camera rotation.
            to_sun: (3,) unit vector to the sun, camera frame.
            irradiance: sun irradiance (the renderer's units).
            return_cover: also return the disc's coverage of each pixel.

        Returns:
            (H, W, 3) float32 linear radiance, 0 where neither the Earth nor its glow is; with
            ``return_cover`` also (H, W) float32 coverage of the disc in [0, 1].
        """
        mi, dr = self.mi, self.dr

        def op(v):
            return dr.opaque(mi.Float, float(v))

        e = [op(v) for v in earth_dir]
        m = [[op(spin[a][b]) for b in range(3)] for a in range(3)]
        ray = self._hit(e)
        n = ray["normal"]
        # Earth-fixed coordinates of the point: spin^T n.
        p = tuple(m[0][k] * n[0] + m[1][k] * n[1] + m[2][k] * n[2] for k in range(3))
        out = self._shade(ray, self._albedo(p), [op(v) for v in to_sun], op(irradiance))
        H, W = self.camera.height, self.camera.width
        with kernel_threads():
            dr.eval(*out)
            img = np.stack([np.array(c, np.float32) for c in out], -1).reshape(H, W, 3)
            if return_cover:
                return img, np.array(ray["cover"], np.float32).reshape(H, W)
        return img

    def _hit(self, e) -> dict:
        """Each pixel's ray against the unit sphere at ``distance`` along ``e``: the surface normal at
        the hit (or at the closest approach of a ray that passes by), whether the ray faces the
        Earth, the squared miss distance ``b2`` and the pixel's coverage of the disc."""
        dr = self.dr
        dx, dy, dz = self._d
        D = self.distance
        tca = (dx * e[0] + dy * e[1] + dz * e[2]) * D
        b2 = dr.maximum(D * D - tca * tca, 0.0)
        t = tca - dr.sqrt(dr.maximum(1.0 - b2, 0.0))
        nx, ny, nz = t * dx - D * e[0], t * dy - D * e[1], t * dz - D * e[2]
        inv = dr.rsqrt(dr.maximum(nx * nx + ny * ny + nz * nz, 1e-12))
        facing = tca > 0
        # Signed distance to the limb in pixels, positive inside the disc: the pixel's coverage.
        gamma = dr.acos(dr.clip(tca * (1.0 / D), -1.0, 1.0))
        cover = dr.select(facing, dr.clip(0.5 + (self.rho - gamma) / self._pix, 0.0, 1.0), 0.0)
        return {"normal": (nx * inv, ny * inv, nz * inv), "facing": facing, "b2": b2, "cover": cover}

    def _albedo(self, p) -> list:
        """RGB albedo at the Earth-fixed unit vectors ``p``: oceans, land, ice and clouds."""
        dr = self.dr
        continent = self._fbm(p, 2.0, 10, 1, gain=0.55)
        land = dr.clip((continent - 0.52) * 60.0, 0.0, 1.0)
        lat = dr.abs(p[2])
        dry = dr.clip((self._fbm(p, 6.0, 5, 20) - 0.45) * 6.0 + (0.35 - dr.abs(lat - 0.35)) * 2.0, 0.0, 1.0)
        # Polar caps beyond ~73 deg of latitude, with ragged edges and a textured surface.
        ice = dr.clip((lat + 0.3 * (continent - 0.5) - 0.955) * 25.0, 0.0, 1.0)
        ice_albedo = 0.45 + 0.35 * self._fbm(p, 12.0, 5, 30)
        # Cloud systems (fronts, a few 1000 km) carry cloud fields down to a few km.
        systems = self._fbm((p[0] + 3.1, p[1], p[2]), 2.5, 3, 40)
        cells = self._fbm((p[0] - 1.7, p[1], p[2]), 20.0, 8, 50, gain=0.6)
        cloud = dr.clip((systems - 0.5) * 2.5 + (cells - 0.5) * 4.0 - 0.05, 0.0, 1.0)
        # Thick cloud is not one flat white: its tops keep the texture of the cloud field.
        cloud_albedo = 0.55 + 0.45 * cells
        ocean = (0.015, 0.04, 0.11)
        green, desert = (0.07, 0.10, 0.05), (0.30, 0.23, 0.14)
        alb = []
        for k in range(3):
            ground = dr.lerp(ocean[k], dr.lerp(green[k], desert[k], dry), land)
            ground = dr.lerp(ground, ice_albedo, ice)
            alb.append(dr.lerp(ground, cloud_albedo, cloud))
        return alb

    def _shade(self, ray: dict, alb: list, s, irr) -> list:
        """RGB radiance: the sunlit disc through the haze, and the glow just outside the limb."""
        dr = self.dr
        dx, dy, dz = self._d
        nx, ny, nz = ray["normal"]
        cover = ray["cover"]
        cos_sun = nx * s[0] + ny * s[1] + nz * s[2]
        mu = dr.maximum(-(dx * nx + dy * ny + dz * nz), 0.02)  # cosine of the view angle
        airmass = dr.minimum(1.0 / mu, 40.0)
        lit = dr.clip((cos_sun + 0.12) * (1.0 / 0.3), 0.0, 1.0)  # air stays lit past the terminator
        hb = dr.maximum(dr.sqrt(ray["b2"]) - 1.0, 0.0) * (EARTH_RADIUS_KM / ATMOSPHERE_SCALE_KM)
        glow = dr.select(ray["facing"], dr.exp(-hb) * lit, 0.0)
        haze_col, tau = (0.30, 0.50, 1.0), (0.01, 0.02, 0.045)
        out = []
        for k in range(3):
            trans = dr.exp(-tau[k] * airmass)
            haze = (1.0 - trans) * haze_col[k] * lit * 0.5
            disc = alb[k] * dr.maximum(cos_sun, 0.0) * trans + haze
            outside = glow * haze_col[k] * 0.35
            out.append(irr * (1.0 / math.pi) * (cover * disc + (1.0 - cover) * outside))
        return out

    def coverage(self, earth_dir) -> np.ndarray:
        """(H, W) bool, the pixels whose centre ray meets the Earth's sphere (numpy; for tests)."""
        d = np.stack([np.array(c) for c in self._d], -1).astype(float)
        e = np.asarray(earth_dir, float)
        tca = d @ e * self.distance
        hit = ((self.distance**2 - tca**2) < 1.0) & (tca > 0)
        return hit.reshape(self.camera.height, self.camera.width)
