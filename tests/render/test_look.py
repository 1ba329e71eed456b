"""The two looks: the simple look pinned to reference renders, the realistic look's camera and Earth."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mtlpose.geometry import Camera
from mtlpose.render.config import (
    BackgroundConf,
    RealisticConf,
    RenderConfig,
    RenderConfigError,
    settings_from_config,
)
from mtlpose.render.dataset import DatasetRenderer, render_dataset
from mtlpose.render.earth import EARTH_RADIUS_KM
from mtlpose.render.look import SensorDraw, expose
from mtlpose.render.poses import PoseSampler
from tests.helpers.render import render_config

pytestmark = pytest.mark.render

# The renders of 4 images of preset=quick and preset=learn (num_images=4) as the renderer wrote them
# before the looks existed (llvm_ad_rgb), kept in tests/render/reference/<preset>/. They are compared by
# value, not by hash: numpy picks its SIMD kernels by CPU, so the last digits of a float printed as
# text differ between machines (an AVX-512 and an AVX2 CPU print different label files for the same
# render), while a real change of the renderer moves a keypoint by far more than the tolerance.
REFERENCE = Path(__file__).parent / "reference"

# Tolerances, each far below what a renderer change produces and far above float rounding:
# keypoints and box in pixels, the pose to float64 precision, other floats relative.
TOL = {"keypoints_px": 1e-6, "bbox_xyxy": 1e-6, "q_vbs2tango_true": 1e-12, "r_Vo2To_vbs_true": 1e-12}
REL = 1e-9
IMAGE_LEVELS = 1  # an image pixel may differ by at most 1 of 255 levels ...
IMAGE_SHARE = 0.005  # ... in at most 0.5 % of its values
MASK_SHARE = 0.01  # a mask may flip at most 1 % as many pixels as the target covers (edge pixels)

# "quick" is the quick preset of that time (all attitudes, 1-25 m, written at 256 px, the simple look:
# today's learn preset with those poses; the quick preset now renders the realistic look), "learn"
# the learn preset of that time.
PINNED_SETTINGS = {
    "quick": [
        "preset=learn",
        "look=simple",
        "resolution.write=256",
        "poses.range_m=[1.0,25.0]",
        "poses.center_margin=0.1",
        "poses.attitude_spread_deg=180",
        "poses.attitude_nominal=[1.0,0.0,0.0,0.0]",
    ],
    "learn": ["preset=learn", "look=simple"],
}


def _value_differences(got, want, where: str, key: str = "") -> list[str]:
    """Where two JSON values differ beyond the tolerances (``key`` picks a float's tolerance)."""
    if isinstance(want, dict):
        if not isinstance(got, dict) or set(got) != set(want):
            return [f"{where}: keys {sorted(got) if isinstance(got, dict) else got} != {sorted(want)}"]
        return [d for k in want for d in _value_differences(got[k], want[k], f"{where}.{k}", k)]
    if isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            return [f"{where}: {got} != {want}"]
        pairs = enumerate(zip(got, want, strict=True))
        return [d for i, (g, w) in pairs for d in _value_differences(g, w, f"{where}[{i}]", key)]
    if isinstance(want, float) and not isinstance(got, bool) and isinstance(got, int | float):
        tol = TOL.get(key, REL * max(1.0, abs(want)))
        return [] if abs(got - want) <= tol else [f"{where}: {got!r} != {want!r} (tolerance {tol:g})"]
    return [] if type(got) is type(want) and got == want else [f"{where}: {got!r} != {want!r}"]


def render_differences(got: Path, want: Path) -> list[str]:
    """What differs between the dataset folder ``got`` and the reference ``want`` beyond the stated
    tolerances: the settings, every label value, every image and mask pixel."""
    from mtlpose.render.writer import read_png

    diffs = []
    for sub in ("images", "masks", "labels"):
        names = sorted(p.name for p in (want / sub).iterdir())
        if sorted(p.name for p in (got / sub).iterdir()) != names:
            diffs.append(f"{sub}: other files than {names}")
            continue
        for name in names:
            if sub == "labels":
                g, w = (json.loads((d / sub / name).read_text()) for d in (got, want))
                diffs += _value_differences(g, w, f"{sub}/{name}")
                continue
            g, w = (read_png(d / sub / name).astype(int) for d in (got, want))
            if g.shape != w.shape:
                diffs.append(f"{sub}/{name}: shape {g.shape} != {w.shape}")
                continue
            off = np.abs(g - w)
            if sub == "masks" and (off > 0).sum() > max(2, MASK_SHARE * (w > 0).sum()):
                diffs.append(f"{sub}/{name}: {(off > 0).sum()} pixels differ ({(w > 0).sum()} in the target)")
            if sub == "images" and (off.max() > IMAGE_LEVELS or (off > 0).mean() > IMAGE_SHARE):
                share = (off > 0).mean()
                diffs.append(f"{sub}/{name}: up to {off.max()} levels, {share:.2%} of values differ")
    return diffs


@pytest.mark.parametrize("preset", ["quick", "learn"])
def test_simple_look_renders_as_the_old_renderer(tmp_path, preset):
    from mtlpose.render.variant import find_llvm

    if not find_llvm():
        pytest.skip("the reference renders are llvm_ad_rgb renders")
    cfg = render_config(
        *PINNED_SETTINGS[preset], "num_images=4", f"out_dir={tmp_path}", "progress=false", "contact_sheet=0"
    )
    s = settings_from_config(cfg)
    assert s.look == "simple"
    want = json.loads((REFERENCE / preset / "render_settings.json").read_text())
    assert _value_differences(json.loads(json.dumps(s.fingerprint())), want, "render_settings") == []
    DatasetRenderer(s).run()
    assert render_differences(tmp_path, REFERENCE / preset) == []


def test_the_reference_comparison_catches_a_real_change(tmp_path):
    """The comparison above is not blind: a keypoint moved by 1e-5 px, a pose component changed in
    its 10th digit, one image pixel two levels brighter and a mask grown by one pixel each fail."""
    import shutil

    import cv2

    from mtlpose.render.writer import read_png, write_png

    ref = REFERENCE / "learn"
    assert render_differences(ref, ref) == []
    cases = {}
    for case in ("keypoint", "pose", "image", "mask"):
        d = tmp_path / case
        shutil.copytree(ref, d)
        cases[case] = d
    label = cases["keypoint"] / "labels" / "img000002.json"
    data = json.loads(label.read_text())
    data["keypoints_px"][5][1] += 1e-5
    label.write_text(json.dumps(data))
    label = cases["pose"] / "labels" / "img000001.json"
    data = json.loads(label.read_text())
    data["r_Vo2To_vbs_true"][2] *= 1 + 1e-10
    label.write_text(json.dumps(data))
    image = read_png(ref / "images" / "img000003.png").copy()
    image[10, 20, 1] = min(255, int(image[10, 20, 1]) + 2) if image[10, 20, 1] < 254 else 250
    write_png(cases["image"] / "images" / "img000003.png", image)
    mask = cv2.dilate(read_png(ref / "masks" / "img000000.png"), np.ones((3, 3), np.uint8))
    write_png(cases["mask"] / "masks" / "img000000.png", mask)
    where = {case: render_differences(d, ref) for case, d in cases.items()}
    assert [w.split(":")[0] for w in where["keypoint"]] == ["labels/img000002.json.keypoints_px[5][1]"]
    assert [w.split(":")[0] for w in where["pose"]] == ["labels/img000001.json.r_Vo2To_vbs_true[2]"]
    assert [w.split(":")[0] for w in where["image"]] == ["images/img000003.png"]
    assert [w.split(":")[0] for w in where["mask"]] == ["masks/img000000.png"]


def _realistic(out_dir, *overrides, num_images=6, seed=3):
    """The paper preset, small: 256 px rendered, 128 px written, 8 spp."""
    cfg = render_config(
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


@pytest.mark.parametrize("stars", [False, True])
def test_simple_look_draws_the_same_earth_outside_the_mask(tmp_path, stars):
    """The simple look's Earth is the realistic look's analytic one: with the Earth in view the mask
    is that of the same pose in black space, and every pixel outside it shows the Earth's radiance
    (over the disc, without the stars behind it)."""
    from mtlpose.render.writer import linear_to_srgb8

    common = [
        "preset=learn", "look=simple", "num_images=3", "spp=4", f"background.stars={str(stars).lower()}",
        "progress=false", "contact_sheet=0", "background.earth_probability=1.0",
    ]  # fmt: skip
    earth = DatasetRenderer(
        settings_from_config(render_config(*common, "background.earth=true", f"out_dir={tmp_path}/e"))
    )
    black = DatasetRenderer(
        settings_from_config(render_config(*common, "background.earth=false", f"out_dir={tmp_path}/b"))
    )
    for i in range(3):
        img, m1, _ = earth.render_image(i)
        _, m0, _ = black.render_image(i)
        np.testing.assert_array_equal(m1, m0)
        shot = earth.sampler.shot(earth.s.seed, i)
        assert shot.light.earth_in_view
        radiance, cover = earth.earth.render(*_earth_args(earth, i), return_cover=True)
        want = linear_to_srgb8(radiance * shot.exposure)
        # Away from the target's edge (the written pixels it may partly cover), the Earth alone.
        far = ~_dilated(m1) & (cover == 1)
        assert far.sum() > 100
        np.testing.assert_allclose(img[far].astype(int), want[far].astype(int), atol=1)


def _dilated(mask):
    import cv2

    return cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0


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
    paper = settings_from_config(render_config("preset=paper"))
    cam = Camera(512, 512, 35.0)
    s = PoseSampler(paper, cam, np.zeros(3))
    rho = math.asin(EARTH_RADIUS_KM / (EARTH_RADIUS_KM + paper.background.altitude_km))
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
    earth = BackgroundConf(earth=True)
    simple, realistic = (
        RenderConfig(out_dir="x", num_images=1, background=earth, look=k) for k in ("simple", "realistic")
    )
    a, b = PoseSampler(simple, cam, np.zeros(3)), PoseSampler(realistic, cam, np.zeros(3))
    for i in range(5):
        np.testing.assert_array_equal(a.shot(1, i).q, b.shot(1, i).q)
        np.testing.assert_array_equal(a.shot(1, i).t, b.shot(1, i).t)


def _srgb_to_linear(v):
    x = v / 255.0
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def test_sensor_noise_follows_shot_and_read_statistics():
    flat = np.full((256, 256, 3), 0.25, np.float32)
    r = RealisticConf(full_well_e=1000.0, defocus_px=[0.0, 0.0], bloom=False)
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
    off = expose(img, RealisticConf(full_well_e=0, bloom=False), draw)
    on = expose(img, RealisticConf(full_well_e=0, bloom=True), draw)
    assert off[32, 36].max() == 0 and on[32, 36].min() > 0


def test_configs_choose_the_look():
    quick = settings_from_config(render_config("preset=quick"))  # the main job's data: the paper's look
    assert quick.look == "realistic" and quick.background.earth and quick.background.earth_probability == 0.5
    assert settings_from_config(render_config("preset=learn")).look == "simple"
    paper = settings_from_config(render_config("preset=paper"))
    assert paper.look == "realistic" and paper.background.earth and paper.background.earth_probability == 0.5
    assert settings_from_config(render_config()).fingerprint() == paper.fingerprint()
    assert settings_from_config(render_config("preset=trajectory")).look == "realistic"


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
        settings_from_config(render_config(override))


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
    r = RealisticConf()
    a, b = expose(img, r, draw, (20, 20, 30, 30)), expose(img, r, draw)
    # Same signal either way; only the background's random numbers differ.
    assert abs(a[20:30, 20:30].mean() - b[20:30, 20:30].mean()) < 3
    assert abs(a[40:, 40:].mean() - b[40:, 40:].mean()) < 0.5
