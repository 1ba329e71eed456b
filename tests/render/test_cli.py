import re
import subprocess
import sys
from pathlib import Path

import pytest

from mtlpose.render.config import RenderConfig, RenderConfigError, SplitsConf, settings_from_config
from tests.helpers.render import render_config

REPO = Path(__file__).resolve().parents[2]


def test_default_is_paper_setup():
    s = settings_from_config(render_config())
    assert s.num_images == 40000 and s.resolution.render == (1024, 1024) and s.resolution.write == (512, 512)
    assert s.splits == SplitsConf(0.7, 0.2, 0.1) and s.poses.range_m == [1.0, 25.0]
    assert s.camera.fov_deg == 35.0 and s.mode == "random"
    assert s.look == "realistic" and s.background.earth and not s.background.stars


def test_schema_defaults_are_render_yaml():
    """Settings built in Python (tests, benchmarks) default to the values render.yaml gives without a
    preset."""
    s = settings_from_config(render_config("~preset"))
    assert s == RenderConfig(out_dir=s.out_dir, num_images=s.num_images, repo=s.repo, name=s.name)


def test_presets():
    s = settings_from_config(render_config("preset=quick"))
    assert s.out_dir == Path(REPO) / "data" / "quick"
    assert s.num_images == 2400 and s.resolution.render == (256, 256) and s.resolution.write == (128, 128)
    assert s.poses.range_m == [3.0, 6.0] and s.poses.attitude_spread_deg == 60  # the learn distribution
    # the main job trains on the physically based look, the Earth in about half of the frames
    assert s.look == "realistic" and s.background.earth and s.background.earth_probability == 0.5
    s = settings_from_config(render_config("preset=learn"))
    assert s.out_dir == Path(REPO) / "data" / "learn" and s.num_images == 6000
    assert s.resolution.render == (256, 256) and s.resolution.write == (128, 128)
    assert s.poses.range_m == [3.0, 6.0] and s.poses.attitude_spread_deg == 60


def test_every_preset_composes():
    presets = sorted((REPO / "conf" / "render" / "preset").glob("*.yaml"))
    assert {"learn", "paper", "quick"} <= {p.stem for p in presets}  # the folder the configs use
    for p in presets:
        settings_from_config(render_config(f"preset={p.stem}", "out_dir=/tmp/unused"))


@pytest.mark.parametrize(
    "override, match",
    [
        ("poses.range_m=[25,1]", "range_m"),
        ("spp=0", "spp"),
        ("mode=spiral", "unknown mode"),
        ("poses.attitude_spread_deg=0", "attitude_spread_deg"),
        ("poses.attitude_nominal=[1,1,0,0]", "unit quaternion"),
    ],
)
def test_bad_options_from_config(override, match):
    with pytest.raises(RenderConfigError, match=match):
        settings_from_config(render_config(override))


@pytest.mark.parametrize(
    "override, match",
    [
        # Unknown keys, rejected by the schema, name the key and list the valid ones.
        ("+spp_max=4", r"unknown option 'spp_max'; valid: repo, name, out_dir, .*progress"),
        ("+poses.trajectory.speed=1", r"unknown poses.trajectory option 'speed'; valid: sequence_length"),
        ("+splits.dev=0.1", r"unknown splits option 'dev'; valid: train, validation, test"),
        # Wrong types name the option.
        ("spp=many", r"^spp: Value 'many' of type 'str' could not be converted to Integer"),
        ("spp=2.5", r"^spp: Value '2.5' of type 'float' could not be converted to Integer"),
        ("background.earth=maybe", r"^background.earth: Value 'maybe' is not a valid bool"),
        ("sun.max_phase_deg=wide", r"^sun.max_phase_deg: Value 'wide' of type 'str' is incompatible"),
        ("resolution.render=[512,512,3]", r"resolution.render must be an integer or \[W, H\]"),
        ("sensor.noise_std=[0.1]", r"sensor.noise_std must have 2 values, got \[0.1\]"),
        ("~num_images", r"missing option num_images"),  # the options without a default
        ("camera.focal_mm=39.47", r"camera.focal_mm and camera.pixel_pitch_um must be given together"),
    ],
)
def test_schema_rejects_unknown_keys_and_wrong_types(override, match):
    with pytest.raises(RenderConfigError, match=match):
        settings_from_config(render_config(override))


def test_schema_keeps_numbers_as_written():
    """An integer in the config stays an integer in the settings (the settings file records it so)."""
    s = settings_from_config(
        render_config("preset=learn", "sun.max_phase_deg=100", "poses.center_margin=0.2")
    )
    assert type(s.sun.max_phase_deg) is int and type(s.poses.center_margin) is float
    assert s.poses.range_m == [3.0, 6.0] and s.fingerprint()["poses"]["sun_max_phase_deg"] == 100
    # A DictConfig is read the same as the plain dict it holds.
    from omegaconf import OmegaConf

    cfg = render_config("preset=quick")
    assert settings_from_config(OmegaConf.create(cfg)) == settings_from_config(cfg)


@pytest.mark.slow
def test_cli_bad_option_gives_one_clear_error(tmp_path):
    """(6) through the real entry point: exit code 2, one error line, no traceback."""
    proc = subprocess.run(
        [sys.executable, "-m", "mtlpose.render.cli", f"out_dir={tmp_path}", "num_images=2", "spp=0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("mtlpose-render: error:")]
    assert errors == ["mtlpose-render: error: spp must be a positive integer, got 0"]


def test_cli_rejects_a_lens_that_contradicts_the_fov(tmp_path):
    """The paper's 39.47 mm at 5.86 um/px is an 8.7 deg FOV over 1024 px, not 35 deg."""
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mtlpose.render.cli",
            f"out_dir={tmp_path}",
            "num_images=2",
            "camera.focal_mm=39.47",
            "camera.pixel_pitch_um=5.86",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "6735.5 px" in proc.stderr and "1623.9 px" in proc.stderr
    assert not any(tmp_path.iterdir())


@pytest.mark.slow  # a real render through the entry point
def test_render_log_to_a_file_has_no_progress_frames(tmp_path):
    """`mtlpose-render > log 2>&1`: no carriage-return frames of a bar, and the log still says how
    long the render took (progress=true is the default: the bar is for terminals only)."""
    log = tmp_path / "render.log"
    with log.open("w") as f:
        proc = subprocess.run(
            [
                sys.executable, "-m", "mtlpose.render.cli", f"out_dir={tmp_path / 'ds'}", "num_images=3",
                "resolution.render=64", "resolution.write=32", "spp=2", "look=simple", "contact_sheet=0",
            ],
            stdout=f, stderr=subprocess.STDOUT, timeout=300,
        )  # fmt: skip
    text = log.read_text()
    assert proc.returncode == 0, text[-2000:]
    assert "\r" not in text and re.search(r"rendered 3 images in \d+\.\d s", text), text[-2000:]
