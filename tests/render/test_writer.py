import numpy as np
import pytest

from mtlpose.data.format import atomic_write
from mtlpose.render.writer import (
    add_noise,
    downsample_area,
    linear_to_srgb8,
    mask_bbox,
    read_png,
    write_png,
)


def test_mask_bbox_continuous_extent():
    m = np.zeros((10, 12), bool)
    m[2:5, 3:9] = True
    assert mask_bbox(m) == [3.0, 2.0, 9.0, 5.0]
    assert mask_bbox(np.zeros((4, 4), bool)) is None


def test_downsample_area_is_block_mean():
    rng = np.random.default_rng(0)
    img = rng.uniform(size=(8, 8, 3)).astype(np.float32)
    out = downsample_area(img, 4, 4)
    np.testing.assert_allclose(out[1, 2], img[2:4, 4:6].mean((0, 1)), rtol=1e-6)
    assert downsample_area(img, 8, 8) is img
    assert downsample_area(img, 6, 6).shape == (6, 6, 3)


def test_srgb_endpoints_and_monotone():
    x = np.linspace(0, 1.5, 50, dtype=np.float32)[None, :, None].repeat(3, -1)
    y = linear_to_srgb8(x)[0, :, 0].astype(int)
    assert y[0] == 0 and y[-1] == 255 and np.all(np.diff(y) >= 0)
    # The sRGB standard maps linear 0.5 to 0.7354 (188 of 255) and 0.002 (linear segment) to 0.0258.
    assert linear_to_srgb8(np.full((1, 1, 3), 0.5, np.float32))[0, 0, 0] == 188
    assert linear_to_srgb8(np.full((1, 1, 3), 0.002, np.float32))[0, 0, 0] == 7


def test_noise_statistics():
    img = np.full((200, 200, 3), 128, np.uint8)
    out = add_noise(img, 0.02, np.random.default_rng(0)).astype(float)
    assert abs(out.mean() - 128) < 0.2 and abs(out.std() - 0.02 * 255) < 0.2
    assert add_noise(img, 0.0, np.random.default_rng(0)) is img


def test_png_round_trip_and_atomic(tmp_path):
    rgb = np.random.default_rng(1).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    write_png(tmp_path / "a.png", rgb)
    np.testing.assert_array_equal(read_png(tmp_path / "a.png"), rgb)
    write_png(tmp_path / "m.png", (rgb[..., 0] > 100).astype(np.uint8) * 255)
    assert read_png(tmp_path / "m.png").ndim == 2
    with pytest.raises(TypeError, match="str or bytes"):
        atomic_write(tmp_path / "b.bin", [1, 2])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "m.png"]  # no temp file left
