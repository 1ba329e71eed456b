"""The two looks of a dataset, and the camera of the realistic one (exposure, optics, noise).

``simple`` is the renderer as it was first written: flat-shaded boxes, the linear image scaled by
the exposure jitter, clipped and quantised; its images are kept byte for byte (the CPU training
presets ``quick`` and ``learn`` use it). ``realistic`` renders the detailed Tango and an analytic
Earth, and passes the linear image through a camera model, in this order:

1. exposure: a fixed gain per preset (``realistic.exposure``) times the jitter 2**U(-s, s) of
   ``sensor.exposure_stops``;
2. defocus: a Gaussian blur of ``realistic.defocus_px`` (sigma, written pixels), drawn per image;
3. bloom (optional): the light above full scale spreads into a halo, as charge and lens glare do;
4. noise: shot noise (Poisson statistics of ``realistic.full_well_e`` electrons at full scale, as a
   Gaussian of variance x / full_well) and Gaussian read noise ``sensor.noise_std``, drawn per image;
5. clip to full scale and encode as 8-bit sRGB.

Stars are not drawn in the realistic look: at an exposure that keeps a sunlit target below full
scale, the brightest star (Sirius) reaches about 2e-3 of a sunlit surface's level (see
:data:`STAR_TO_TARGET`), one or two 8-bit steps, inside the read noise; every other star is 3 to 1000
times fainter still. A camera exposed for the target does not see the sky.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mtlpose.render.config import RealisticConf
from mtlpose.render.writer import _SRGB

# A magnitude -1.5 star (Sirius, the brightest) gives 1.1e-7 W/m^2 at the aperture; a sunlit
# surface of albedo 0.3 has radiance 0.3 * 1361 / pi = 130 W/m^2/sr, i.e. 4.6e-5 W/m^2 over one
# pixel (0.6 mrad square, 35 deg over 1024 px). The star, focused into one pixel, is that fraction
# (2.4e-3) of the surface's level; dimmer stars are less still.
STAR_TO_TARGET = 1.1e-7 / (130.0 * (np.radians(35.0) / 1024) ** 2)


@dataclass(frozen=True)
class SensorDraw:
    """The camera's per-image draws (written into the image's label).

    Attributes:
        seed: seed of the noise.
        gain: exposure gain (base exposure times the jitter).
        defocus_px: blur sigma, written pixels.
        read_noise: read noise std on [0, 1] values.
    """

    seed: int
    gain: float
    defocus_px: float
    read_noise: float

    def to_json(self) -> dict:
        return {
            "seed": self.seed,
            "gain": round(self.gain, 6),
            "defocus_px": round(self.defocus_px, 4),
            "read_noise": round(self.read_noise, 6),
        }


def draw_sensor(
    realism: RealisticConf, exposure_jitter: float, noise_std: float, rng: np.random.Generator
) -> SensorDraw:
    """The per-image camera draws from a stream of their own (the pose draws stay untouched)."""
    return SensorDraw(
        seed=int(rng.integers(0, 2**31 - 1)),
        gain=realism.exposure * exposure_jitter,
        defocus_px=float(rng.uniform(*realism.defocus_px)),
        read_noise=noise_std,
    )


def expose(
    linear: np.ndarray,
    realism: RealisticConf,
    draw: SensorDraw,
    region: tuple[int, int, int, int] | None = None,
) -> np.ndarray:
    """The camera of the realistic look on a linear (H, W, 3) float32 image at the written resolution.

    Args:
        linear: radiance; must be 0 outside ``region``.
        realism: camera settings.
        draw: this image's draws.
        region: ``(x0, y0, x1, y1)`` holding every non-zero pixel (the target's window in black
            space), or None for the whole frame. Outside it (widened by the blur and bloom radii)
            the image is read noise alone, so only the region is filtered: the same image, faster.

    Returns:
        (H, W, 3) uint8 sRGB.
    """
    H, W = linear.shape[:2]
    reach = int(np.ceil(3 * max(draw.defocus_px, realism.bloom_sigma_px if realism.bloom else 0.0))) + 1
    cv2.setRNGSeed(draw.seed)  # OpenCV's generator is per thread: seeded here, drawn in this order
    if region is None:
        x0, y0, x1, y1 = 0, 0, W, H
        out = None
    else:
        x0, y0 = max(0, region[0] - reach), max(0, region[1] - reach)
        x1, y1 = min(W, region[2] + reach), min(H, region[3] + reach)
        out = _read_noise8(H, W, draw.read_noise)
    if x1 <= x0 or y1 <= y0:
        return out
    x = linear[y0:y1, x0:x1] * np.float32(draw.gain)
    if draw.defocus_px > 0:
        x = cv2.GaussianBlur(x, (0, 0), draw.defocus_px, borderType=cv2.BORDER_REFLECT)
    if realism.bloom:
        excess = np.maximum(x - 1.0, 0.0)
        if excess.any():
            halo = cv2.GaussianBlur(excess, (0, 0), realism.bloom_sigma_px, borderType=cv2.BORDER_CONSTANT)
            x = x + np.float32(realism.bloom_strength) * halo.mean(-1, keepdims=True)
    # Shot noise (variance x / full well) and read noise from one unit Gaussian draw per value.
    var = np.float32(draw.read_noise**2)
    if realism.full_well_e > 0:
        var = np.maximum(x, 0.0) * np.float32(1.0 / realism.full_well_e) + var
    noise = np.empty(x.shape, np.float32)
    # As one channel: with three, OpenCV reads the scalar std as (1, 0, 0) and leaves two noiseless.
    cv2.randn(noise.reshape(noise.shape[0], -1), 0.0, 1.0)
    x = x + np.sqrt(var) * noise
    if out is None:
        return _to_srgb8_inplace(x)
    out[y0:y1, x0:x1] = _to_srgb8_inplace(x)
    return out


# Index k of the sRGB table is the linear value k / 65535; _SRGB_STEP[c - 1] is the first index that
# encodes to code c (1..255), so a linear value x gets code >= c exactly when x >= _SRGB_STEP[c - 1].
_SRGB_STEP = np.searchsorted(_SRGB, np.arange(1, 256), side="left") / 65535.0
# The probability at the centre of each of the 65536 bins of a 16-bit uniform.
_U16_CENTRES = (np.arange(65536) + 0.5) / 65536.0


def _read_noise8(H: int, W: int, std: float) -> np.ndarray:
    """(H, W, 3) uint8 sRGB of pure read noise max(0, std * N(0, 1)) on black, drawn from its exact
    distribution over 8-bit codes by inverting it (a 16-bit uniform per value; codes rarer than
    1 / 65536, beyond ~4.3 std, are not drawn). Same law as noising, clipping and encoding a zero
    frame, at a tenth of the cost."""
    u = np.empty((H, W * 3), np.uint16)
    cv2.randu(u, 0, 65536)
    if std <= 0:
        return np.zeros((H, W, 3), np.uint8)
    return np.take(_read_noise_table(std), u).reshape(H, W, 3)


def _read_noise_table(std: float) -> np.ndarray:
    """(65536,) uint8: the code of each 16-bit uniform, the number of codes c whose P(code >= c)
    exceeds the uniform's bin centre."""
    # P(code >= c) for c = 1..255, decreasing; it exceeds the first n_c bin centres.
    p_ge = 0.5 * np.array([math.erfc(t / (std * math.sqrt(2.0))) for t in _SRGB_STEP])
    n_c = np.searchsorted(_U16_CENTRES, p_ge, side="left")
    # Bin k gets the number of codes with n_c > k: 255 minus those with n_c <= k.
    return (255 - np.cumsum(np.bincount(n_c, minlength=65537))[:65536]).astype(np.uint8)


def _to_srgb8_inplace(x: np.ndarray) -> np.ndarray:
    """:func:`mtlpose.render.writer.linear_to_srgb8`, overwriting its float input (no temporaries)."""
    np.clip(x, 0.0, 1.0, out=x)
    x *= 65535.0
    return _SRGB[x.astype(np.uint16)]


def exposure_stats(image8: np.ndarray, mask: np.ndarray) -> tuple[float, float] | None:
    """Share of the target's pixels that are clipped (any channel at 255) and the target's mean
    8-bit level, over the mask; None for an empty mask."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if len(rows) == 0:
        return None
    box = np.s_[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]  # the mask's extent: fewer pixels to scan
    px = image8[box][mask[box]]
    return float((px == 255).any(-1).mean()), float(px.mean())


def summarise(stats: list[tuple[float, float] | None]) -> dict:
    """Dataset-level exposure summary from per-image :func:`exposure_stats`."""
    s = np.array([x for x in stats if x is not None], float).reshape(-1, 2)
    if len(s) == 0:
        return {"images_with_target": 0}
    clip, level = s[:, 0], s[:, 1]
    return {
        "images_with_target": len(s),
        "clipped_share_median": round(float(np.median(clip)), 5),
        "clipped_share_p90": round(float(np.quantile(clip, 0.9)), 5),
        "images_clipped_le_5pct": round(float((clip <= 0.05).mean()), 4),
        "target_mean_level_median": round(float(np.median(level)), 2),
        "target_mean_level_p10_p90": [round(float(np.quantile(level, q)), 2) for q in (0.1, 0.9)],
    }


def describe(summary: dict) -> str:
    if not summary.get("images_with_target"):
        return "target exposure: no image shows the target"
    lo, hi = summary["target_mean_level_p10_p90"]
    return (
        f"target exposure over {summary['images_with_target']} images: clipped share median "
        f"{100 * summary['clipped_share_median']:.2f} % (90th percentile "
        f"{100 * summary['clipped_share_p90']:.2f} %), {100 * summary['images_clipped_le_5pct']:.0f} % of "
        f"images <= 5 % clipped; mean level median {summary['target_mean_level_median']:.0f}/255 "
        f"(10-90 %: {lo:.0f}-{hi:.0f})"
    )
