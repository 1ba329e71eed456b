"""The grid's sweeper: the product of the params, then the extra cells, as Hydra launches them."""

from hydra_plugins.mtlpose_grid_sweeper.grid_sweeper import expand, with_extra


def test_extra_cells_copy_the_first_matching_job_and_replace_keys():
    jobs = expand({"tasks": "p,ph", "weighting": "ew,dwa"}, ["seed=0", "trainer.max_epochs=2"])
    assert len(jobs) == 4 and jobs[0] == ["tasks=p", "weighting=ew", "seed=0", "trainer.max_epochs=2"]
    extra = [
        {"match": {"tasks": "ph", "weighting": "dwa"}, "set": ["seed=1"]},
        {"match": {"tasks": "ph"}, "set": ["+stop_after=0.34"]},
        {"match": {"tasks": "hsb"}, "set": ["seed=1"]},  # not in this grid: dropped
        {"match": {"tasks": "ph", "weighting": "dwa"}, "set": ["seed=1"]},  # a duplicate: once
    ]
    out = with_extra(jobs, extra)
    assert out[:4] == jobs and len(out) == 6
    assert out[4] == ["tasks=ph", "weighting=dwa", "trainer.max_epochs=2", "seed=1"]
    assert out[5] == ["tasks=ph", "weighting=ew", "seed=0", "trainer.max_epochs=2", "+stop_after=0.34"]


def test_the_grids_use_the_sweeper_with_seed_replicates_and_two_early_checks():
    from tests.helpers.configs import compose_config

    for grid in ("quick", "paper"):
        cfg = compose_config("train", [f"sweep={grid}"])
        from hydra.core.hydra_config import HydraConfig

        sweeper = HydraConfig.get().sweeper
        assert sweeper._target_ == "hydra_plugins.mtlpose_grid_sweeper.grid_sweeper.GridSweeper"
        jobs = expand(sweeper.params, [], sweeper.extra)
        seeds = [j for j in jobs if "seed=1" in j]
        early = [j for j in jobs if any(o.startswith("stop_after=") for o in j)]
        assert len(jobs) == 48 + len(seeds) + len(early) and len(seeds) >= 6, grid
        shares = sorted(o for j in early for o in j if o.startswith("stop_after="))
        assert shares == ["stop_after=0.34", "stop_after=0.67"], grid  # a large and a moderate known loss
        assert cfg.stop_after is None  # a grid cell trains the whole schedule


def test_the_apps_register_plugins_that_hydra_can_instantiate():
    """In a fresh interpreter, as ``mtlpose-train`` and ``mtlpose-render`` start: the registered grid
    sweeper extends the BasicSweeper Hydra's scan left in place (a class imported before the scan
    extends the replaced one, and its ``super()`` fails), and both plugins instantiate."""
    import subprocess
    import sys

    code = (
        "import mtlpose.sweep.app, mtlpose.render.cli\n"
        "from hydra.core.plugins import Plugins\n"
        "from hydra._internal.core_plugins import basic_sweeper\n"
        "from omegaconf import OmegaConf\n"
        "p = Plugins.instance()\n"
        "grid = p.class_name_to_class['hydra_plugins.mtlpose_grid_sweeper.grid_sweeper.GridSweeper']\n"
        "assert issubclass(grid, basic_sweeper.BasicSweeper)\n"
        "grid(max_batch_size=None, params={'tasks': 'p,ph'}, extra=[])\n"
        "name = 'hydra_plugins.mtlpose_submitit_launcher.slurm_launcher.SlurmLauncher'\n"
        "assert name in p.class_name_to_class\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-3000:]
