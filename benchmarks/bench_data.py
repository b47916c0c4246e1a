"""Demonstrations: collection, conversion beside ManiSkill3's replay tool, storage and reading.

Also conversion with action conversion (``action_convert``: the demo's PushCube demonstrations,
motion-planned in joint positions, converted to end-effector deltas), this code beside the code
before garbage collection left start-up objects alone (``BEFORE_FREEZE``)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np

from common import OUT, SRC, bagbc_at, report, source_at, timer

EPISODES = int(os.environ.get("BENCH_EPISODES", "10"))
BEFORE_FREEZE = "a43ba38^"


def action_convert(episodes: int = 50, rounds: int = 2) -> None:
    """Frames/s of ``bagbc convert --control-mode pd_ee_delta_pos`` (the demo's conversion) of the
    same PushCube demonstrations by ``BEFORE_FREEZE`` and by this code, one process each,
    interleaved ``rounds`` times, best of each; and whether both wrote the same frames. Fifty
    episodes by default, so that a process's start-up does not set the figure (it does not in a
    study's or the demo's conversion of 150)."""
    from bagbc.data import Dataset

    work = OUT / "action-convert"
    old = source_at(BEFORE_FREEZE, "action_convert")
    if old is None:
        return
    new = SRC
    raw = work / f"demos-{episodes}" / "PushCube-v1.h5"
    if not raw.exists():
        bagbc_at(new, "collect", "--env", "PushCube-v1", "--episodes", str(episodes), "--out", str(raw.parent))
    frames = sum(e["elapsed_steps"] for e in json.loads(raw.with_suffix(".json").read_text())["episodes"])
    best = {"before": 0.0, "after": 0.0}
    for _ in range(rounds):
        for name, src in (("before", old), ("after", new)):
            t0 = time.perf_counter()
            bagbc_at(src, "convert", str(raw), "--out", str(work / name), "--control-mode", "pd_ee_delta_pos",
                     "--obs.points", "512", "--procs", "1", "--overwrite")
            best[name] = max(best[name], frames / (time.perf_counter() - t0))
    a, b = Dataset(work / "before"), Dataset(work / "after")
    ra, rb = a.read(np.arange(a.num_frames)), b.read(np.arange(b.num_frames))
    same = a.num_frames == b.num_frames and all(np.array_equal(ra[k], rb[k]) for k in ra)
    report(f"convert action_conversion PushCube-v1 episodes={episodes} frames={frames}",
           before_frames_per_s=best["before"], after_frames_per_s=best["after"],
           ratio=best["after"] / best["before"], same_frames=same)


def main() -> None:
    os.environ["BAGBC_PROGRESS"] = "0"
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.data import BootstrapSampler, Dataset
    from bagbc.sim.observe import ObsConfig

    work = OUT / "data"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)

    # -- collection ---------------------------------------------------------------------------
    for procs in (1, 2):
        with timer() as t:
            raw = collect(CollectConfig(env="PickCube-v1", episodes=2 * EPISODES, out=work / f"raw{procs}", procs=procs))
        report(f"collect PickCube-v1 procs={procs}", episodes=2 * EPISODES, seconds=t["s"], episodes_per_s=2 * EPISODES / t["s"])

    # a raw file of EPISODES episodes for the conversion comparison
    raw = collect(CollectConfig(env="PickCube-v1", episodes=EPISODES, out=work / "raw", seed=1000))
    frames = sum(e["elapsed_steps"] for e in json.loads(raw.with_suffix(".json").read_text())["episodes"])

    # -- conversion: ManiSkill3's replay tool vs bagbc, same raw file, one process each --------------
    ms_dir = work / "ms"
    ms_dir.mkdir()
    shutil.copy(raw, ms_dir / raw.name)
    shutil.copy(raw.with_suffix(".json"), ms_dir / raw.with_suffix(".json").name)
    cmd = [sys.executable, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path", str(ms_dir / raw.name),
           "-o", "pointcloud", "--save-traj", "--use-env-states", "-b", "physx_cpu", "--num-envs", "1"]
    with timer() as t:
        subprocess.run(cmd, check=True, capture_output=True)
    ms_out = next(p for p in ms_dir.glob("*.pointcloud.*.h5"))
    ms_fps = frames / t["s"]
    ms_bpf = ms_out.stat().st_size / frames
    report("convert maniskill_replay_tool", frames=frames, seconds=t["s"], frames_per_s=ms_fps, bytes_per_frame=int(ms_bpf))

    results = {}
    for render in ("fast", "full"):
        with timer() as t:
            out = convert(ConvertConfig(raw=raw, out=work / f"ds-{render}", obs=ObsConfig(render=render)))
        size = sum(p.stat().st_size for p in out.iterdir())
        results[render] = (frames / t["s"], size / frames)
        report(f"convert bagbc render={render} points=1200", frames=frames, seconds=t["s"],
               frames_per_s=frames / t["s"], bytes_per_frame=int(size / frames))
    fps, bpf = results["fast"]
    report("convert ratio bagbc_vs_maniskill", frames_per_s_ratio=fps / ms_fps, bytes_per_frame_ratio=bpf / ms_bpf)
    with timer() as t:
        convert(ConvertConfig(raw=raw, out=work / "ds-2procs", procs=2))
    report("convert bagbc render=fast procs=2", frames_per_s=frames / t["s"])

    # -- reading ------------------------------------------------------------------------------
    ds = Dataset(work / "ds-fast")
    rng = np.random.default_rng(0)
    ds.read(rng.integers(0, ds.num_frames, 64))
    n, batch = 0, 256
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 3.0:
        ds.read(rng.integers(0, ds.num_frames, batch))
        n += batch
    report("read random_access batch=256", samples_per_s=n / (time.perf_counter() - t0))

    # -- memory for a 1.5M-frame dataset while training -----------------------------------------
    N, M = 1_500_000, 20
    bpf = results["fast"][1]
    sampler = BootstrapSampler(np.arange(N), members=M, seed=0)
    sampler.indices(0, 1024)
    resident_sampler = sum(r.nbytes for r in sampler.resamples) + sum(p.nbytes for p in sampler._perm_cache.values())
    per_frame_mapped = ds.frames("state").itemsize * ds.state_dim + ds.frames("action").itemsize * ds.action_dim + 14
    report("memory dataset=1.5M_frames", on_disk_gb=N * bpf / 1e9, if_resident_gb=N * (1200 * 16 + per_frame_mapped) / 1e9,
           streamed_resident_mb=resident_sampler / 1e6, mapped_per_frame_arrays_mb=N * per_frame_mapped / 1e6)
    action_convert()


if __name__ == "__main__":
    from common import bench_args

    part = bench_args(__doc__, ["action_convert"]).part
    if part == "action_convert":
        action_convert()
    else:
        main()
