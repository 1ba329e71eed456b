import numpy as np
import pytest
import torch

from mtlpose.geometry import Camera, project_body_points, quaternion_to_rotation_matrix
from mtlpose.render.scene import Lighting, Scene, look_at_matrix
from mtlpose.render.tango import Model, Part, box_mesh, tango_model

pytestmark = pytest.mark.render

POSE_Q = np.array([0.9, 0.2, -0.3, 0.25]) / np.linalg.norm([0.9, 0.2, -0.3, 0.25])
POSE_T = np.array([0.12, -0.08, 1.6])
LIGHT = Lighting(np.array([0.0, 0.0, 1.0]), 8.0)


def _R(q):
    return quaternion_to_rotation_matrix(torch.as_tensor(q)).numpy()


def _markers(points, size=0.006):
    parts = [Part(f"m{i}", "emitter", *box_mesh(p - size / 2, p + size / 2)) for i, p in enumerate(points)]
    return Model(parts, [f"m{i}" for i in range(len(points))], np.asarray(points))


def test_camera_markers_render_at_projection():
    """Small emissive cubes at known body points appear where K projects them (within 0.5 px)."""
    pts = np.array([[0.0, 0.0, 0.0], [0.25, -0.15, 0.1], [-0.3, 0.2, -0.2], [0.2, 0.3, 0.3]])
    cam = Camera(128, 128, 35.0)
    scene = Scene(_markers(pts), cam, spp=64)
    scene.set_pose(_R(POSE_Q), POSE_T, LIGHT)
    img = scene.render(seed=1).sum(-1)
    uv = project_body_points(pts, POSE_Q, POSE_T, cam.K).numpy()
    for u, v in uv:
        j0, i0 = int(u) - 4, int(v) - 4
        patch = img[i0 : i0 + 9, j0 : j0 + 9]
        assert patch.sum() > 0
        ii, jj = np.mgrid[i0 : i0 + 9, j0 : j0 + 9]
        # Pixel (j, i) covers [j, j+1): its centre is j + 0.5 in the continuous convention.
        cu = (patch * (jj + 0.5)).sum() / patch.sum()
        cv = (patch * (ii + 0.5)).sum() / patch.sum()
        # 0.25 rather than 0.5: a half-pixel convention slip must fail.
        assert abs(cu - u) < 0.25 and abs(cv - v) < 0.25, (u, v, cu, cv)


def test_window_render_matches_full_frame():
    cam = Camera(96, 96, 35.0)
    scene = Scene(tango_model(), cam, spp=32)
    R, t = _R(POSE_Q), np.array([0.1, 0.05, 3.0])
    scene.set_pose(R, t, Lighting(np.array([0.2, -0.3, 0.93]) / np.linalg.norm([0.2, -0.3, 0.93]), 8.0))
    win = scene.window(R, t)
    assert win is not None
    x0, y0, x1, y1 = win
    full = scene.render(seed=5)
    part = scene.render(seed=5, window=win)
    outside = full.copy()
    outside[y0:y1, x0:x1] = 0
    assert np.all(outside == 0), "the window misses lit pixels"
    assert np.all(part[:y0] == 0) and np.all(part[y1:] == 0)
    # Same estimator, different random numbers: means agree to Monte Carlo noise.
    assert abs(part.mean() - full.mean()) < 0.05 * full.mean()
    again = scene.render(seed=5, window=win)
    np.testing.assert_array_equal(part, again)


def test_lean_pool_changes_threads_not_pixels():
    """Inside lean_pool the pool has no worker between kernels and its size around them; the
    renders and masks are the same as with the pool left alone, and the size comes back."""
    import drjit as dr

    from mtlpose.render.scene import kernel_threads, lean_pool

    cam = Camera(96, 96, 35.0)
    scene = Scene(tango_model(), cam, spp=8)
    if not scene.variant.startswith("llvm"):
        pytest.skip("the thread pool is the LLVM backend's")
    R, t = _R(POSE_Q), np.array([0.1, 0.05, 3.0])
    scene.set_pose(R, t, Lighting(np.array([0.2, -0.3, 0.93]) / np.linalg.norm([0.2, -0.3, 0.93]), 8.0))
    win = scene.window(R, t)

    def images():
        rgb, cover = scene.render_window(7, win, alpha=True)
        return rgb, cover, scene.render(7, win), scene.render(7), scene.mask(48, 48)

    size = dr.thread_count()
    before = images()
    with lean_pool():
        lean = 1 if size > 1 else size
        assert dr.thread_count() == lean
        with kernel_threads():
            assert dr.thread_count() == size
        assert dr.thread_count() == lean
        during = images()
        assert dr.thread_count() == lean
    assert dr.thread_count() == size
    for a, b in zip(before, during, strict=True):
        np.testing.assert_array_equal(a, b)


def test_mask_is_exact_at_pixel_centres():
    """A box of known extent: its mask is the set of pixel centres inside its projected outline."""
    lo, hi = np.array([-0.2, -0.15, -0.1]), np.array([0.2, 0.15, 0.1])
    model = Model([Part("box", "white_paint", *box_mesh(lo, hi))], ["c"], np.zeros((1, 3)))
    cam = Camera(64, 64, 35.0)
    scene = Scene(model, cam, spp=1)
    R, t = _R(POSE_Q), np.array([0.05, 0.0, 1.5])
    scene.set_pose(R, t, LIGHT)
    mask = scene.mask(48, 48)
    # Truth: a pixel-centre ray hits the box iff the slab test succeeds.
    small = cam.scaled(48, 48)
    jj, ii = np.meshgrid(np.arange(48) + 0.5, np.arange(48) + 0.5)
    d_cam = np.stack([(jj - 24) / small.fx, (ii - 24) / small.fy, np.ones_like(jj)], -1)
    d = d_cam @ R  # body-frame directions (R^T d)
    o = -R.T @ t
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tnear = np.minimum(t1, t2).max(-1)
    tfar = np.maximum(t1, t2).min(-1)
    truth = (tnear <= tfar) & (tfar > 0)
    assert truth.sum() > 50
    assert np.array_equal(mask, truth)


def test_look_at_matrix_is_rotation():
    m = look_at_matrix(np.array([0.3, -0.2, 0.9]))[:3, :3]
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(m[:, 2], np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9]))


def test_spp_must_be_positive():
    with pytest.raises(ValueError, match="spp"):
        Scene(tango_model(), Camera(32, 32, 35.0), spp=0)


@pytest.mark.slow
def test_scalar_variant_mask_and_image_agree_with_llvm():
    """The scalar fallback (AOV mask at pixel centres, full-frame render) gives the same mask."""
    from mtlpose.render.variant import find_llvm

    if not find_llvm():
        pytest.skip("llvm_ad_rgb unavailable")
    cam = Camera(48, 48, 35.0)
    R, t = _R(POSE_Q), np.array([0.05, 0.02, 2.5])
    out = {}
    for v in ("scalar_rgb", "llvm_ad_rgb"):
        scene = Scene(tango_model(), cam, spp=16, variant=v)
        scene.set_pose(R, t, LIGHT)
        out[v] = scene.mask(32, 32), scene.render(seed=2)
    (ms, imgs), (ml, imgl) = out["scalar_rgb"], out["llvm_ad_rgb"]
    assert ms.sum() > 20
    # Thin rods may split a pixel centre differently in the two ray tracers; the body must not.
    assert (ms != ml).sum() <= 2
    assert abs(imgs.mean() - imgl.mean()) < 0.1 * imgl.mean()


def test_stars_are_drawn_but_not_in_mask():
    """The star field lights pixels of the background; the mask is the target's alone."""
    cam = Camera(64, 64, 35.0)
    R, t = _R(POSE_Q), np.array([0.0, 0.0, 4.0])
    plain = Scene(tango_model(), cam, spp=4)
    stars = Scene(tango_model(), cam, spp=4, stars=(200_000, 1.0))
    for s in (plain, stars):
        s.set_pose(R, t, LIGHT)
    m0, m1 = plain.mask(64, 64), stars.mask(64, 64)
    assert m0.sum() > 10 and np.array_equal(m0, m1)
    lit, dark = (s.render(seed=0).sum(-1) > 0 for s in (stars, plain))
    assert (lit & ~m0).sum() > (dark & ~m0).sum() + 100
