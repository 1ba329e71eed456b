"""Textured materials of the detailed Tango (``look: realistic``): wrinkled MLI and a cell-grid panel.

Every texture is generated from a seed, so a dataset's look depends only on its settings. The
textures are periodic (built from integer-frequency Fourier series) and tile without seams.

Convention:
    Texture (u, v) of a box face runs along its two in-plane axes in metres divided by the tile size
    (:data:`MLI_TILE_M`); the panel's top face maps its whole extent to [0, 1]^2, u along body x and
    v along body y.
"""

from __future__ import annotations

import numpy as np

MLI_TILE_M = 0.4
"""Edge of one MLI texture tile, metres (the wrinkle pattern repeats at this period)."""

PANEL_CELLS = (8, 12)
"""Solar cells along body x and y on the top panel."""
PANEL_FRAME = 0.035
"""Width of the panel's aluminium frame as a fraction of the panel edge."""


def periodic_field(
    size: int, rng: np.random.Generator, slope: float, k_min: float, k_max: float
) -> np.ndarray:
    """(size, size) zero-mean, unit-std periodic random field with power spectrum ~ k**-slope on
    wavenumbers (cycles per tile) in [k_min, k_max]."""
    k = np.fft.fftfreq(size, 1.0 / size)
    kk = np.hypot(k[:, None], k[None, :])
    amp = np.where((kk >= k_min) & (kk <= k_max), np.maximum(kk, 1e-6) ** (-slope / 2), 0.0)
    spec = amp * (rng.normal(size=(size, size)) + 1j * rng.normal(size=(size, size)))
    f = np.fft.ifft2(spec).real
    return (f - f.mean()) / (f.std() + 1e-12)


def mli_textures(seed: int, size: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """Crumpled-foil textures of one MLI blanket.

    The height field is ridged noise: the absolute value of band-limited noise has sharp creases at
    its zero lines, which is how a crumpled foil folds; a smoother component adds the large billows.

    Returns:
        (size, size, 3) float32 tangent-space normal map encoded as n / 2 + 1/2 (Mitsuba's
        ``normalmap``) and (size, size, 1) float32 GGX roughness alpha in [0.15, 0.45].
    """
    rng = np.random.default_rng([seed, 0x4D4C49])
    # Creases 5-20 cm apart on a 40 cm tile, billows of a tile: a blanket, not a sandpaper.
    creases = -np.abs(periodic_field(size, rng, 2.5, 2, 8))
    billows = periodic_field(size, rng, 3.0, 1, 4)
    h = 0.6 * creases + 0.4 * billows
    # Slope in height units per texel; the factor sets how far the normals tilt (median ~15 deg).
    gy, gx = np.gradient(h)
    tilt = 8.0
    n = np.stack([-gx * tilt, -gy * tilt, np.ones_like(h)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rough = periodic_field(size, rng, 2.5, 1, 12)
    alpha = np.clip(0.3 + 0.08 * rough + 0.05 * creases, 0.15, 0.45)
    return (n * 0.5 + 0.5).astype(np.float32), alpha[..., None].astype(np.float32)


def panel_textures(seed: int, size: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """The top solar panel: a grid of dark cells with silver gaps and busbars inside a metal frame.

    Returns:
        (size, size, 1) float32 metal weight (1: aluminium frame, gaps and busbars; 0: a cell under
        its cover glass) and (size, size, 3) float32 linear cell reflectance (a slight per-cell tint).
    """
    rng = np.random.default_rng([seed, 0x50414E])
    t = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(t, t, indexing="xy")  # u along body x (columns), v along body y (rows)
    f = PANEL_FRAME
    inside = (u > f) & (u < 1 - f) & (v > f) & (v < 1 - f)
    nx, ny = PANEL_CELLS
    cu, cv = (u - f) / (1 - 2 * f) * nx, (v - f) / (1 - 2 * f) * ny
    fu, fv = cu - np.floor(cu), cv - np.floor(cv)
    gap = (np.minimum(fu, 1 - fu) < 0.03) | (np.minimum(fv, 1 - fv) < 0.02)
    # Two busbars per cell across the long side.
    busbar = np.abs(fu - 1 / 3) < 0.008
    busbar |= np.abs(fu - 2 / 3) < 0.008
    metal = ~inside | gap | busbar
    idx = np.clip(np.floor(cu), 0, nx - 1).astype(int) * ny + np.clip(np.floor(cv), 0, ny - 1).astype(int)
    tint = rng.uniform(0.8, 1.25, nx * ny)[idx]
    cell = np.array([0.010, 0.016, 0.055])[None, None] * tint[..., None]
    return metal[..., None].astype(np.float32), cell.astype(np.float32)


def realistic_materials(mi, seed: int = 0) -> dict[str, dict]:
    """Mitsuba BSDF dicts of the detailed Tango's materials (keys as in ``tango.MATERIALS``).

    Args:
        mi: the imported ``mitsuba`` module (variant already set).
        seed: texture seed.
    """

    def bitmap(a: np.ndarray, raw: bool = True) -> dict:
        return {"type": "bitmap", "bitmap": mi.Bitmap(a), "raw": raw, "filter_type": "bilinear"}

    out = {}
    for k, (name, metal) in enumerate((("gold_mli", "Au"), ("silver_mli", "Ag"))):
        normals, alpha = mli_textures(seed + k)
        out[name] = {
            "type": "normalmap",
            "normalmap": bitmap(normals),
            "bsdf": {
                "type": "roughconductor",
                "material": metal,
                "distribution": "ggx",
                "alpha": bitmap(alpha),
            },
        }
    metal, cell = panel_textures(seed)
    out["solar_panel"] = {
        "type": "blendbsdf",
        "weight": bitmap(metal),
        "bsdf_0": {
            # A cell: dark substrate under a smooth cover glass (a specular dielectric coating).
            "type": "roughplastic",
            "distribution": "ggx",
            "alpha": 0.03,
            "int_ior": 1.5,
            "diffuse_reflectance": bitmap(cell, raw=False),
        },
        "bsdf_1": {"type": "roughconductor", "material": "Al", "distribution": "ggx", "alpha": 0.2},
    }
    return out
