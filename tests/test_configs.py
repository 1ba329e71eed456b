"""Every option of every config group composes (Hydra's compose API) and resolves.

The groups and options are read from the folders under ``conf/``, so a new yaml is covered by being
there. ``${hydra:...}`` values are given as Hydra gives them when a job starts (its output folder, its
job number); mandatory values (``???``) left unset fail. A launcher option that extends a plugin's
config composes where the plugin is installed and is skipped, naming the package, where it is not.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf, open_dict

from mtlpose.paths import CONF, ROOT
from tests.helpers.configs import compose_config

# Folders of conf/ that are not option groups of conf/train.yaml: Hydra's own groups (below, with
# hydra/), mtlpose-render's presets (below, with render.yaml), and machine-local settings (git-ignored).
NOT_TRAIN_GROUPS = {"hydra", "render", "local"}

# The configs of Hydra's launcher plugins that our launcher files extend: (pip package, module).
LAUNCHER_PLUGINS = {
    "basic": (None, None),  # Hydra's own
    "joblib": ("hydra-joblib-launcher", "hydra_plugins.hydra_joblib_launcher"),
    "submitit_local": ("hydra-submitit-launcher", "hydra_plugins.hydra_submitit_launcher"),
    "submitit_slurm": ("hydra-submitit-launcher", "hydra_plugins.hydra_submitit_launcher"),
    "ray": ("hydra-ray-launcher", "hydra_plugins.hydra_ray_launcher"),
    "ray_aws": ("hydra-ray-launcher", "hydra_plugins.hydra_ray_launcher"),
}


def _options(folder: Path) -> list[str]:
    return sorted(p.stem for p in folder.glob("*.yaml"))


def _defaults_groups(config: Path) -> set[str]:
    """The groups a primary config's defaults list names (``optional``/``override`` stripped)."""
    groups = set()
    for entry in OmegaConf.load(config).get("defaults", []):
        if not isinstance(entry, str):
            (key,) = entry.keys()
            groups.add(key.split()[-1])
    return groups


def _train_cases() -> list[tuple[str, str]]:
    cases = []
    for folder in sorted(p for p in CONF.iterdir() if p.is_dir() and p.name not in NOT_TRAIN_GROUPS):
        cases += [(folder.name, option) for option in _options(folder)]
    for folder in sorted(p for p in (CONF / "hydra").iterdir() if p.is_dir()):
        cases += [(f"hydra/{folder.name}", option) for option in _options(folder)]
    return cases


TRAIN_CASES = _train_cases()
TRAIN_DEFAULTS = _defaults_groups(CONF / "train.yaml")


def _compose(config_name: str, overrides: list[str], out: Path):
    """Compose and resolve a primary config as a job sees it; returns the config (hydra node kept)."""
    cfg = compose_config(config_name, overrides, hydra=True)
    with open_dict(cfg):  # what Hydra sets when the job starts
        cfg.hydra.runtime.output_dir = str(out)
        cfg.hydra.job.num = 0
    HydraConfig.instance().set_config(cfg)
    job = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    OmegaConf.to_container(job, resolve=True, throw_on_missing=True)
    OmegaConf.to_container(cfg.hydra, resolve=True)
    return cfg


def _launcher_base(option: str) -> str:
    """The plugin config a launcher file of ours extends, following our own files."""
    folder = CONF / "hydra" / "launcher"
    seen = [option]
    while True:
        entries = OmegaConf.load(folder / f"{seen[-1]}.yaml").get("defaults", [])
        bases = [e for e in entries if isinstance(e, str) and e != "_self_"]
        assert len(bases) == 1, f"hydra/launcher/{seen[-1]}.yaml: expected one base config, got {entries}"
        (base,) = bases
        if base in LAUNCHER_PLUGINS:
            assert not (folder / f"{base}.yaml").is_file(), (
                f"conf/hydra/launcher/{base}.yaml hides the plugin's {base!r} config (a defaults entry "
                f"'{base}' names our file, not the plugin's): give our file another name"
            )
            return base
        assert base not in seen and (folder / f"{base}.yaml").is_file(), (
            f"hydra/launcher/{seen[-1]}.yaml extends {base!r}: neither another launcher file of ours "
            "nor a plugin's config listed in LAUNCHER_PLUGINS"
        )
        seen.append(base)


@pytest.mark.parametrize(("group", "option"), TRAIN_CASES, ids=[f"{g}={o}" for g, o in TRAIN_CASES])
def test_every_train_option_composes_and_resolves(group, option, tmp_path):
    if group == "hydra/launcher":
        package, module = LAUNCHER_PLUGINS[_launcher_base(option)]
        if module and importlib.util.find_spec(module) is None:
            pytest.skip(
                f"hydra/launcher={option} needs the launcher plugin package {package} (not installed)"
            )
    prefix = "" if group in TRAIN_DEFAULTS or group.startswith("hydra/") else "+"
    cfg = _compose("train", [f"{prefix}{group}={option}"], tmp_path)
    assert cfg.hydra.runtime.choices[group] == option
    if group == "hydra/launcher":
        assert cfg.hydra.launcher._target_


def test_the_groups_are_found():
    groups = {g for g, _ in TRAIN_CASES}
    expected = {"tasks", "weighting", "experiment", "sweep", "data", "model", "trainer", "tracking"}
    assert expected | {"hydra/launcher", "hydra/job_logging", "hydra/hydra_logging"} <= groups
    assert len([o for g, o in TRAIN_CASES if g == "tasks"]) == 12


PRESETS = [*_options(CONF / "render" / "preset"), None]


@pytest.mark.parametrize("preset", PRESETS, ids=[str(p) for p in PRESETS])
def test_every_render_preset_composes_and_resolves(preset, tmp_path):
    cfg = _compose("render", [f"preset={preset}" if preset else "~preset"], tmp_path)
    assert cfg.hydra.runtime.choices.get("preset") == preset
    assert cfg.num_images > 0 and cfg.out_dir.startswith(str(ROOT))


def test_report_config_composes_and_resolves(tmp_path):
    cfg = _compose("report", [], tmp_path)
    assert cfg.tracking.uri and cfg.tracking.experiment_name
