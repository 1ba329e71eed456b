"""Render benchmark: pipeline overhead, throughput per resolution and method, one process vs two shards.

    python bench/render.py [--n 60] [--realistic-only] [--rounds 3]
    python bench/render.py --quick          # two images a row, one round: that it runs

Poses are the dataset's own (seed 0, random mode, 1-25 m). The simple look is measured in black
space at 16 spp; the realistic look as the paper preset has it (its spp), twice at 1024 -> 512:
black-space frames (no Earth in view) and Earth frames (the Earth in view in every image). Every
timing is steady state: each configuration first renders two images so that no kernel compile is
counted. The realistic rows alternate the pipeline and the bare render ``--rounds`` times and keep
the fastest run of each: on a machine shared with other jobs both then see the same load, and a
run during which other processes used the CPU is repeated.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _quick import parse

from mtlpose.render.config import RenderConfig, ResolutionConf
from mtlpose.render.dataset import DatasetRenderer
from mtlpose.render.scene import lean_pool


def _settings(out: Path, render: int, write: int, method: str = "auto", **kw) -> RenderConfig:
    return RenderConfig(
        out_dir=out, num_images=10_000, seed=0, resolution=ResolutionConf(render, write), spp=16,
        method=method, progress=False, **kw,
    )  # fmt: skip


def _pipeline(r: DatasetRenderer, indices) -> float:
    """Seconds for mask + render + labels + writes of ``indices``."""
    t0 = time.perf_counter()
    r.render_indices(indices)
    return time.perf_counter() - t0


def _realistic(out: Path, earth: bool, extra: tuple[str, ...] = ()) -> RenderConfig:
    """The paper preset (conf/render/preset/paper.yaml, its spp) at 1024 -> 512, with the Earth in
    view in no image or in every image, and ``extra`` Hydra overrides."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import mtlpose.render.cli as cli
    from mtlpose.render.config import settings_from_config

    overrides = [
        "preset=paper", f"out_dir={out}", "num_images=10000", "progress=false",
        f"background.earth={str(earth).lower()}", "background.earth_probability=1.0", *extra,
    ]  # fmt: skip
    with initialize_config_dir(config_dir=str(cli.REPO / "conf"), version_base="1.3"):
        cfg = compose("render", overrides=overrides)
    s = settings_from_config(OmegaConf.to_container(cfg, resolve=True))
    assert s.look == "realistic" and s.resolution.render == (1024, 1024) and s.resolution.write == (512, 512)
    return s


def _bare(r: DatasetRenderer, indices, window: bool) -> float:
    """Seconds for only moving the scene and rendering (no mask, labels, conversion or files).
    Realistic look: the target's window with its coverage, and the Earth where it is in view. The
    thread pool is kept as the pipeline keeps it (:func:`mtlpose.render.scene.lean_pool`)."""
    with lean_pool():
        return _bare_loop(r, indices, window)


def _bare_loop(r: DatasetRenderer, indices, window: bool) -> float:
    shots = [r.sampler.shot(r.s.seed, i) for i in indices]
    scene = r.scene
    if r.realistic:
        earth = r.earth
        (rw, rh), (ww, _) = r.s.resolution.render, r.s.resolution.write
        f = rw // ww
        t0 = time.perf_counter()
        for s in shots:
            scene.set_pose(s.R, s.t, s.light)
            win = scene.window(s.R, s.t)
            # The same pixels as the pipeline: the window widened to whole written pixels.
            win = (0, 0, rw, rh) if win is None else tuple(f * c for c in r._written_window(win))
            scene.render_window(s.seed, win, alpha=True)
            if s.light.earth_in_view:
                earth.render(s.light.earth_dir_cam, s.light.earth_spin, -s.light.direction_cam, 8.0)
        return time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in shots:
        scene.set_pose(s.R, s.t, s.light)
        if window:
            scene.render_window(s.seed, scene.window(s.R, s.t))
        else:
            scene.render(s.seed)
    return time.perf_counter() - t0


def _interleaved(r: DatasetRenderer, indices, rounds: int, tries: int) -> tuple[float, float]:
    """Seconds for the pipeline and for the bare render of ``indices``: the two one after the
    other, the fastest of ``rounds`` runs each (runs during which other processes used the CPU are
    repeated, see :func:`_quiet`)."""
    pipe = bare = float("inf")
    for _ in range(rounds):
        pipe = min(pipe, _quiet(lambda: _pipeline(r, indices), tries=tries))
        bare = min(bare, _quiet(lambda: _bare(r, indices, window=True), tries=tries))
    return pipe, bare


def _cpu_ticks() -> tuple[int, int] | None:
    """(busy ticks of the whole machine, ticks of this process), or None off Linux."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        with open("/proc/self/stat") as f:
            own = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return sum(v) - v[3] - v[4], int(own[11]) + int(own[12])


def _quiet(run, max_other_cores: float = 0.1, tries: int = 5) -> float:
    """Seconds of ``run()``, run again (up to ``tries`` times, fastest kept) while other processes
    used more than ``max_other_cores`` of the CPU during it."""
    import os

    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    best = float("inf")
    for left in range(tries - 1, -1, -1):
        c0 = _cpu_ticks()
        dt = run()
        c1 = _cpu_ticks()
        best = min(best, dt)
        if c0 is None or c1 is None:
            break
        other = ((c1[0] - c0[0]) - (c1[1] - c0[1])) / tick / dt
        if other <= max_other_cores or not left:
            break
        time.sleep(1.0)  # a pause for the other load to pass before the next try
    return best


def _warm(r: DatasetRenderer) -> None:
    r.prepare()
    _pipeline(r, [9998, 9999])
    _bare(r, [9998], window=False)


def shard_worker(out: str, shard: int, n: int) -> None:
    """One of two side-by-side processes: warm up, say so, read the common start time from stdin
    (the parent sends it once both are warm), wait for it, render its share."""
    r = DatasetRenderer(_settings(Path(out), 512, 512, shard=shard, num_shards=2))
    _warm(r)
    print("ready", flush=True)
    start_at = float(sys.stdin.readline())
    while time.time() < start_at:
        time.sleep(0.01)
    _pipeline(r, [i for i in range(n) if i % 2 == shard])
    print(json.dumps({"end": time.time()}))


def two_shards(out: Path, n: int) -> float:
    """Seconds from a common start until the later of two shard processes has rendered its half of
    ``n`` images (each warmed up before the start: no kernel compile counted)."""
    procs = [
        subprocess.Popen(
            [sys.executable, __file__, "--worker", str(out), str(k), str(n)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for k in range(2)
    ]
    for p in procs:
        line = p.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"shard process {p.pid} stopped before rendering: {line!r} (exit {p.wait()})")
    start_at = time.time() + 0.5
    for p in procs:
        p.stdin.write(f"{start_at}\n")
        p.stdin.flush()
    ends = [json.loads(p.communicate()[0].strip().splitlines()[-1])["end"] for p in procs]
    if any(p.returncode for p in procs):
        raise RuntimeError(f"a shard process failed: exit codes {[p.returncode for p in procs]}")
    return max(ends) - start_at


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=60, help="images per 512 px measurement")
    ap.add_argument("--realistic-only", action="store_true", help="only the realistic look's two rows")
    ap.add_argument("--rounds", type=int, default=3, help="runs of each realistic row (fastest kept)")
    ap.add_argument("--tries", type=int, default=5, help="runs of a realistic row while the CPU is shared")
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="override of the realistic rows' config, e.g. png_compression=0 (repeatable)",
    )  # fmt: skip
    ap.add_argument("--worker", nargs=3, help=argparse.SUPPRESS)
    a = parse(ap, n=2, rounds=1, tries=1)
    if a.worker:
        out, shard, n = a.worker
        shard_worker(out, int(shard), int(n))
        return
    n, n_big = a.n, max(8, a.n // 3)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ratios = {}
        for label, earth in (("black space", False), ("Earth frames", True)):
            r = DatasetRenderer(_realistic(tmp / f"real_{earth}", earth, tuple(a.set)))
            _warm(r)
            # (A drawn Earth that would eclipse the sun moves out of view: skip those few.)
            idx = [i for i in range(3 * n) if r.sampler.shot(0, i).light.earth_in_view == earth][:n]
            pipe_r, bare_r = _interleaved(r, idx, a.rounds, a.tries)
            rows.append((f"1024 -> 512, realistic, {label}: pipeline", pipe_r, n))
            rows.append((f"1024 -> 512, realistic, {label}: bare render", bare_r, n))
            ratios[label] = pipe_r / bare_r
        variant = r.scene.variant
        if a.set:
            print(f"realistic rows with {' '.join(a.set)}")
        if a.realistic_only:
            _report(rows, variant, ratios)
            return
        r512 = DatasetRenderer(_settings(tmp / "w512", 512, 512))
        _warm(r512)
        idx = list(range(n))
        pipe = _pipeline(r512, idx)
        bare_w = _bare(r512, idx, window=True)
        bare_f = _bare(r512, idx, window=False)
        variant = r512.scene.variant
        rows.append(("512 -> 512, window: pipeline", pipe, n))
        rows.append(("512 -> 512, window: bare render", bare_w, n))
        rows.append(("512 -> 512, full frame: bare mi.render", bare_f, n))
        rf = DatasetRenderer(_settings(tmp / "f512", 512, 512, method="full"))
        _warm(rf)
        rows.append(("512 -> 512, full frame: pipeline", _pipeline(rf, idx), n))
        r1k = DatasetRenderer(_settings(tmp / "w1024", 1024, 512))
        _warm(r1k)
        big = list(range(n_big))
        pipe_1k = _pipeline(r1k, big)
        bare_1k = _bare(r1k, big, window=True)
        rows.append(("1024 -> 512, window: pipeline", pipe_1k, n_big))
        rows.append(("1024 -> 512, window: bare render", bare_1k, n_big))

        two = two_shards(tmp / "shards", n)

    rows.append(("512 -> 512, window: pipeline, 2 shards", two, n))
    _report(rows, variant, ratios)
    print(f"pipeline / bare render, window, 512       : {pipe / bare_w:.3f}")
    print(f"pipeline / bare render, window, 1024->512 : {pipe_1k / bare_1k:.3f}")
    print(f"pipeline (window) / bare mi.render (full) : {pipe / bare_f:.3f}")
    print(f"two shards / one process, images/min      : {pipe / two:.2f}x")


def _report(rows, variant: str, ratios: dict) -> None:
    print(
        f"\nrender benchmark ({variant}, dataset poses 1-25 m; simple look at 16 spp, "
        "realistic look as the paper preset)\n"
    )
    print(f"{'configuration':55s} {'images':>6s} {'s/image':>8s} {'images/min':>10s}")
    for name, sec, k in rows:
        print(f"{name:55s} {k:6d} {sec / k:8.4f} {60 * k / sec:10.0f}")
    print()
    for label, ratio in ratios.items():
        print(f"pipeline / bare render, realistic, {label:13s}: {ratio:.3f}")


if __name__ == "__main__":
    main()
