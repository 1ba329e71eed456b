"""The two looks: the simple look pinned byte for byte, the realistic look's camera and Earth."""

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from mtlpose.geometry import Camera
from mtlpose.render.dataset import DatasetRenderer, RenderConfigError, render_dataset, settings_from_config
from mtlpose.render.look import Realism, SensorDraw, expose
from mtlpose.render.poses import PoseConfig, PoseSampler
from mtlpose.render.scene import EARTH_RADIUS_KM

from .test_cli import _compose

pytestmark = pytest.mark.render

# sha256 of the files of 4 images of preset=quick and preset=learn (num_images=4), recorded with the
# renderer as it was before the looks existed (llvm_ad_rgb). ``render_settings.json`` is the
# settings file as written before the merge.
PINNED = {
    "quick": {
        "images/img000000.png": "584cd6442a49449289278099a0d14a33d1cd55423dfe9df6de190b61e86f958f",
        "images/img000001.png": "676155e8d485f8a31fd31e51f9bd3195e8e6de7f14bc6c9e16ab0f18d068cf9b",
        "images/img000002.png": "bdd1601be0fd59c5e01452f81f630e367fb99b308d626f6b19e6505d17c8be41",
        "images/img000003.png": "05fb42477d3956f3bed2c6fa1fc3a28a74ed69f16fa4f0f6da9833120d125d0b",
        "masks/img000000.png": "8c71cfa388e2b9147ad78232147a29648645ec40309865585c44d6dc5274e686",
        "masks/img000001.png": "a8ae92a09cf0ecf9e6f97ef66635313228c369885195936d954f77473062b715",
        "masks/img000002.png": "71b45074585d865a49cf05b0ab30ecc2a724f87b11323a34053cc662688f1101",
        "masks/img000003.png": "5af0704581dfc86aaa1be1a8af142e6929403662c25f914d0380e63d8e71adc2",
        "labels/img000000.json": "991351ddb2f8328d8f26b93884ddbbe75f9c23fe44440d27af03f4d7a8c1f522",
        "labels/img000001.json": "02ac6ebb459db89ddac613bf0b9b69458ac63a4fece74d11bca83c5f4468188d",
        "labels/img000002.json": "cbbf505bdb99e84c74671801805555b15d71e6d9b5b9637404354be3b463c6a1",
        "labels/img000003.json": "a57feec6145608e20738bb9e51599b0faf2d05e33958cb793b2bd503310496a4",
        "render_settings.json": "f8d3b981fcd82c1a989114803b4bb3aca3f1f7c267da6984ddece482269bebcb",
    },
    "learn": {
        "images/img000000.png": "c705a987cef4853aa1b2880887387b65c490b4edc45dbdc4a7e077236e4c9545",
        "images/img000001.png": "b4097c964aba559dfdd1a10414dd12cd73dd077b441d71b7fa06f9bfb6b88565",
        "images/img000002.png": "e37b46fea1129e21775ab1d5fa6bb734d4da746c5703cf555aa1c0f818833594",
        "images/img000003.png": "142f8568a8daa2dd1d7ffb1bfed4b93de82bcb1d0512cf4f120c38890a4b7218",
        "masks/img000000.png": "57dbdfbfccd28d3873d4705d324a3ff951642a323d3473747230737bc9ee671b",
        "masks/img000001.png": "d01bb547aa8cc552e553e7d058ca14f2ddece8bbe9537f709e205b95870c59eb",
        "masks/img000002.png": "61dad4c179e2fb928aa265c5d873f42dd6b4e1e0543733b969908a806772b09b",
        "masks/img000003.png": "90b870d5af7d15d97e15698591a819ea6131235c8e97ec96f7e79b26d719e952",
        "labels/img000000.json": "0b5c2f0f792a0975dc8a329018ec35a32df171f941b83cec27053525779cd99b",
        "labels/img000001.json": "7b334a79477bb70f29c634f46c9e67331ffaae1b9a233bf71288a14e88c26578",
        "labels/img000002.json": "bc1b13dc6e68fcc7f51673ef9efde35e4388781d52814f2da82aebba3f90699e",
        "labels/img000003.json": "473243a179ee490cc8b52e11f07344d5e123590a9f31f7670f8ce12ca408154a",
        "render_settings.json": "469e3d6022daa88b57201ed14ee9f40045c6ff885ebc2727b186c55bd76665d3",
    },
}


def _sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


# The hashes were taken from the renderer before the looks existed, with these settings: "quick" is the
# quick preset of that time (all attitudes, 1-25 m, written at 256 px), "learn" the learn preset.
PINNED_SETTINGS = {
    "quick": [
        "preset=quick",
        "resolution.write=256",
        "poses.range_m=[1.0,25.0]",
        "poses.center_margin=0.1",
        "poses.attitude_spread_deg=180",
        "poses.attitude_nominal=[1.0,0.0,0.0,0.0]",
    ],
    "learn": ["preset=learn"],
}


@pytest.mark.parametrize("preset", ["quick", "learn"])
def test_simple_look_is_byte_identical_to_the_old_renderer(tmp_path, preset):
    from mtlpose.render.variant import find_llvm

    if not find_llvm():
        pytest.skip("the pinned hashes are llvm_ad_rgb renders")
    cfg = _compose(
        *PINNED_SETTINGS[preset], "num_images=4", f"out_dir={tmp_path}", "progress=false", "contact_sheet=0"
    )
    s = settings_from_config(cfg)
    assert s.look == "simple"
    assert _sha(json.dumps(s.fingerprint(), indent=2).encode()) == PINNED[preset]["render_settings.json"]
    DatasetRenderer(s).run()
    got = {
        f"{sub}/{p.name}": _sha(p.read_bytes())
        for sub in ("images", "masks", "labels")
        for p in sorted((tmp_path / sub).iterdir())
    }
    want = {k: v for k, v in PINNED[preset].items() if k != "render_settings.json"}
    assert got == want


def _realistic(out_dir, *overrides, num_images=6, seed=3):
    """The paper preset, small: 256 px rendered, 128 px written, 8 spp."""
    cfg = _compose(
        "preset=paper", f"out_dir={out_dir}", f"num_images={num_images}", f"seed={seed}",
        "resolution.render=256", "resolution.write=128", "spp=8", "progress=false", "contact_sheet=4",
        *overrides,
    )  # fmt: skip
    return settings_from_config(cfg)


def test_paper_exposure_keeps_highlights_and_shadows(tmp_path):
    """Issue criteria on a small render of the paper settings: median clipped share of the target
    <= 1 %, >= 90 % of images <= 5 % clipped, and shadow sides stay dark (no fill light)."""
    root = tmp_path / "exp"
    render_dataset(_realistic(root, "contact_sheet=0", num_images=32, seed=5))
    summary = json.loads((root / "render_settings.json").read_text())["exposure_summary"]
    assert summary["images_with_target"] >= 20
    assert summary["clipped_share_median"] <= 0.01
    assert summary["images_clipped_le_5pct"] >= 0.9
    from mtlpose.render.writer import read_png

    dark = []
    for p in sorted((root / "images").iterdir()):
        m = read_png(root / "masks" / p.name) > 127
        if m.sum() > 30:
            dark.append((read_png(p)[m].max(-1) < 25).mean())
    # Most views show some face turned from the sun, and it renders near black.
    assert np.median(dark) > 0.05


def test_same_seed_same_realistic_image(tmp_path):
    a = DatasetRenderer(_realistic(tmp_path / "a", seed=2))
    b = DatasetRenderer(_realistic(tmp_path / "b", seed=2))
    c = DatasetRenderer(_realistic(tmp_path / "c", seed=3))
    for i in range(2):
        ia, ma, ra = a.render_image(i)
        ib, mb, rb = b.render_image(i)
        np.testing.assert_array_equal(ia, ib)
        np.testing.assert_array_equal(ma, mb)
        assert ra.extra == rb.extra and "sensor" in ra.extra
    assert not np.array_equal(c.render_image(0)[0], a.render_image(0)[0])


def test_mask_never_includes_earth(tmp_path):
    """With the Earth in view the mask is the mask of the same pose in black space, and the Earth
    lights pixels outside it."""
    earth = DatasetRenderer(_realistic(tmp_path / "e", "background.earth_probability=1.0"))
    black = DatasetRenderer(_realistic(tmp_path / "b", "background.earth=false"))
    seen = 0
    for i in range(6):
        img, m1, rec = earth.render_image(i)
        _, m0, _ = black.render_image(i)
        assert rec.extra["earth_in_view"]
        np.testing.assert_array_equal(m1, m0)
        radiance, cover = earth.earth.render(*_earth_args(earth, i), return_cover=True)
        # Where the Earth is in daylight (above ~20/255 after the exposure), it is drawn.
        lit = (radiance.min(-1) * rec.extra["sensor"]["gain"] > 0.01) & ~m1
        if lit.sum() > 100:
            seen += 1
            assert np.median(img[lit]) > 15
    assert seen >= 2


def _earth_args(r, i):
    light = r.sampler.shot(r.s.seed, i).light
    return light.earth_dir_cam, light.earth_spin, -light.direction_cam, light.irradiance


@pytest.mark.parametrize("altitude_km, theta_deg", [(35786.0, 0.0), (500.0, 80.0), (2000.0, 60.0)])
def test_earth_angular_radius_in_pixels(altitude_km, theta_deg):
    """The drawn disc's limb lies where asin(R / (R + h)) puts it, along the line through its centre."""
    from mtlpose.render.earth import EarthRenderer
    from mtlpose.render.variant import select_variant

    select_variant("auto")
    cam = Camera(256, 256, 35.0)
    er = EarthRenderer(cam, altitude_km)
    rho = math.asin(EARTH_RADIUS_KM / (EARTH_RADIUS_KM + altitude_km))
    th = math.radians(theta_deg)
    e = np.array([math.sin(th), 0.0, math.cos(th)])  # centre towards +x (right of the frame)
    _, cover = er.render(e, np.eye(3), np.array([0.0, 0.0, -1.0]), 8.0, return_cover=True)
    row = cover[128]  # the row through the principal point holds the centre's direction
    # Covered share of the row, in pixels, against the limb at angle theta - rho (left of centre).
    limb_u = 128 + cam.fx * math.tan(th - rho) if th > rho else None
    if limb_u is None:  # disc centred in the frame: its edge at f tan(rho) either side
        edge = cam.fx * math.tan(rho)
        assert abs(row.sum() - 2 * edge) < 1.0
        assert abs(cover[:, 128].sum() - 2 * edge) < 1.0
    else:
        assert abs((256 - row.sum()) - limb_u) < 1.0
    # Nearest-Earth pixel values of the analytic coverage agree with the numpy ray-sphere test.
    assert ((cover > 0.5) != er.coverage(e)).sum() <= 2 * 256


def test_earth_is_in_view_in_about_half_and_never_eclipses_the_sun():
    paper = settings_from_config(_compose("preset=paper"))
    cfg, cam = paper.poses, Camera(512, 512, 35.0)
    s = PoseSampler(cfg, cam, np.zeros(3), earth=True, realism=paper.realism)
    rho = math.asin(EARTH_RADIUS_KM / (EARTH_RADIUS_KM + cfg.altitude_km))
    shots = [s.shot(0, i) for i in range(400)]
    in_view = np.mean([x.light.earth_in_view for x in shots])
    assert 0.4 < in_view < 0.6
    for x in shots:
        e, to_sun = x.light.earth_dir_cam, -x.light.direction_cam
        assert math.degrees(math.acos(np.clip(e @ to_sun, -1, 1))) > math.degrees(rho) + 2.9
        assert x.light.earthshine > 0 or (1 - e @ to_sun) < 1e-6
        if not x.light.earth_in_view:
            # Out of view: no pixel of the frame meets the disc.
            corner = math.atan(math.hypot(256, 256) / cam.fx)
            assert math.acos(e[2]) > rho + corner


def test_simple_and_realistic_poses_agree():
    cam = Camera(128, 128, 35.0)
    a = PoseSampler(PoseConfig(), cam, np.zeros(3), earth=True)
    b = PoseSampler(PoseConfig(), cam, np.zeros(3), earth=True, realism=Realism())
    for i in range(5):
        np.testing.assert_array_equal(a.shot(1, i).q, b.shot(1, i).q)
        np.testing.assert_array_equal(a.shot(1, i).t, b.shot(1, i).t)


def _srgb_to_linear(v):
    x = v / 255.0
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def test_sensor_noise_follows_shot_and_read_statistics():
    flat = np.full((256, 256, 3), 0.25, np.float32)
    r = Realism(full_well_e=1000.0, defocus_px=(0.0, 0.0), bloom=False)
    out = _srgb_to_linear(expose(flat, r, SensorDraw(seed=1, gain=1.0, defocus_px=0.0, read_noise=0.0)))
    assert abs(out.mean() - 0.25) < 0.002
    assert abs(out.std() / math.sqrt(0.25 / 1000.0) - 1) < 0.15
    dark = np.zeros((256, 256, 3), np.float32)
    out = _srgb_to_linear(expose(dark, r, SensorDraw(seed=1, gain=1.0, defocus_px=0.0, read_noise=0.01)))
    # A normal clipped at 0 from below: mean sigma / sqrt(2 pi).
    assert abs(out.mean() / (0.01 / math.sqrt(2 * math.pi)) - 1) < 0.1
    a = expose(flat, r, SensorDraw(seed=1, gain=1.0, defocus_px=0.0, read_noise=0.0))
    b = expose(flat, r, SensorDraw(seed=1, gain=1.0, defocus_px=0.0, read_noise=0.0))
    np.testing.assert_array_equal(a, b)


def test_bloom_spreads_light_above_full_scale():
    img = np.zeros((64, 64, 3), np.float32)
    img[32, 32] = 50.0
    draw = SensorDraw(seed=0, gain=1.0, defocus_px=0.0, read_noise=0.0)
    off = expose(img, Realism(full_well_e=0, bloom=False), draw)
    on = expose(img, Realism(full_well_e=0, bloom=True), draw)
    assert off[32, 36].max() == 0 and on[32, 36].min() > 0


def test_configs_choose_the_look():
    assert settings_from_config(_compose("preset=quick")).look == "simple"
    assert settings_from_config(_compose("preset=learn")).look == "simple"
    paper = settings_from_config(_compose("preset=paper"))
    assert paper.look == "realistic" and paper.background.earth and paper.background.earth_probability == 0.5
    assert settings_from_config(_compose()).fingerprint() == paper.fingerprint()
    assert settings_from_config(_compose("preset=trajectory")).look == "realistic"


@pytest.mark.parametrize(
    "override, match",
    [
        ("look=photo", "unknown look 'photo'; choose one of simple, realistic"),
        ("+realistic.glare=1", "unknown realistic option.*valid: detail"),
        ("background.stars=true", "stars cannot be used with look=realistic"),
        ("realistic.exposure=0", "realistic.exposure"),
        ("realistic.defocus_px=[1,0]", "defocus_px"),
    ],
)
def test_bad_look_options(override, match):
    with pytest.raises(RenderConfigError, match=match):
        settings_from_config(_compose(override))


def test_detailed_tango_keeps_dimensions_and_keypoints():
    from mtlpose.render.tango import tango_model

    flat, detail = tango_model(), tango_model(detail=True)
    np.testing.assert_array_equal(flat.keypoints_m, detail.keypoints_m)
    verts = np.concatenate([p.vertices for p in detail.parts])
    d = np.linalg.norm(detail.keypoints_m[:, None] - verts[None], axis=-1).min(1)
    assert d.max() < 1e-9  # every keypoint is a vertex of the detailed mesh
    bus = np.concatenate([p.vertices for p in detail.parts if p.name.startswith("bus")])
    np.testing.assert_allclose(bus.max(0) - bus.min(0), [0.74, 0.568, 0.30], atol=1e-9)
    assert all(
        p.uv is not None for p in detail.parts if p.material in ("gold_mli", "silver_mli", "solar_panel")
    )


def test_realistic_labels_pass_the_dataset_checks(tmp_path):
    """Projection, visibility and bbox = mask extent hold in the realistic look too."""
    from mtlpose.data.format import SPLITS, read_camera, read_keypoints, read_split
    from mtlpose.geometry import project_body_points
    from mtlpose.render.writer import read_png

    root = tmp_path / "r"
    render_dataset(_realistic(root, num_images=4))
    cam = read_camera(root)
    _, pts = read_keypoints(root)
    for rec in (r for s in SPLITS for r in read_split(root, s)):
        uv = project_body_points(pts, rec.q_vbs2tango_true, rec.r_Vo2To_vbs_true, cam.K).numpy()
        np.testing.assert_allclose(rec.keypoints_px, uv, atol=1e-6)
        m = read_png(root / rec.mask) > 127
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        assert rec.bbox_xyxy == [cols[0], rows[0], cols[-1] + 1, rows[-1] + 1]
    sheet = read_png(root / "contact_sheet.png")
    assert sheet.shape[1] == 2 * 4 * 256  # raw beside overlay
    assert Path(root / "render_settings.json").is_file()


def test_black_space_noise_has_the_law_of_noised_black():
    """The background outside the target's region is drawn from the code distribution directly; it
    matches noising a zero frame, clipping and encoding it."""
    from mtlpose.render.look import _read_noise8
    from mtlpose.render.writer import linear_to_srgb8

    rng = np.random.default_rng(0)
    for std in (0.0005, 0.002):
        direct = linear_to_srgb8(np.maximum(std * rng.standard_normal((256, 256, 3)), 0).astype(np.float32))
        drawn = _read_noise8(256, 256, std)
        p, q = (np.bincount(a.ravel(), minlength=64)[:64] / a.size for a in (direct, drawn))
        assert np.abs(p - q).max() < 0.01
    img = np.zeros((64, 64, 3), np.float32)
    img[20:30, 20:30] = 0.5
    draw = SensorDraw(seed=3, gain=1.0, defocus_px=0.5, read_noise=0.001)
    r = Realism()
    a, b = expose(img, r, draw, (20, 20, 30, 30)), expose(img, r, draw)
    # Same signal either way; only the background's random numbers differ.
    assert abs(a[20:30, 20:30].mean() - b[20:30, 20:30].mean()) < 3
    assert abs(a[40:, 40:].mean() - b[40:, 40:].mean()) < 0.5
