"""Point sampling: the cost of farthest-point sampling (``--obs.sampling fps``) per frame against the
baseline's random choice, at 512 and 1200 points, on real point clouds (each task's default
camera), one process: PickCube (~1,800 points left after the ground is dropped, nearly all of them
masks) and bagbc's drawer cabinet (masks and a large background).

Each figure is the time of ``Observer.process`` (raw observation -> frame: group codes, the quotas,
gathering) per frame, the best of ``REPEATS`` passes over the same ``FRAMES`` observations; both
samplings see the same frames. Beside them, the random choice alone on one frame's group codes:
the one-frame path ``downsample`` takes for a single env against the batch path's full sort
(``_choose_rows``), which give the same points in the same order."""

from __future__ import annotations

import os
import time

from common import report

ENVS = ("PickCube-v1", "BagbcOpenDrawer-v1")
FRAMES = int(os.environ.get("BENCH_SAMPLING_FRAMES", "20"))
REPEATS = 3


def _observations(env_id: str, n: int):
    """``n`` raw observations of a few episodes of ``env_id`` (random actions), each with its episode's
    mask table, and the task's groups."""
    import torch

    from bagbc.sim.observe import ObsConfig
    from bagbc.sim.quiet import quiet_maniskill
    from bagbc.envs.scene import make_observed_env
    from bagbc.tasks import get_task

    quiet_maniskill()
    env, observer = make_observed_env(env_id, ObsConfig(), get_task(env_id).groups, control_mode=None)
    env.action_space.seed(0)
    out = []
    seed = 0
    while len(out) < n:
        obs, _ = env.reset(seed=seed)
        observer.reset(obs)
        for _ in range(5):
            out.append((obs, observer.lut))
            obs, *_ = env.step(torch.as_tensor(env.action_space.sample()))
        seed += 1
    env.close()
    return out[:n], observer.spec


def _measure(env_id: str) -> None:
    import torch

    from bagbc.sim.observe import ObsConfig, Observer

    obs_list, spec = _observations(env_id, FRAMES)
    probe = Observer(None, ObsConfig(), spec)
    probe.lut = obs_list[0][1]
    code = probe.codes(obs_list[0][0]["pointcloud"])[0]
    masked, background = int((code < spec.num_groups).sum()), int((code == spec.num_groups).sum())
    for points in (512, 1200):
        best = {}
        for sampling in ("random", "fps"):
            observer = Observer(None, ObsConfig(points=points, sampling=sampling), spec)
            observer.layout = [("agent/qpos", 9)]
            gen = torch.Generator().manual_seed(0)
            t_best = float("inf")
            for _ in range(REPEATS):
                t0 = time.perf_counter()
                for obs, lut in obs_list:
                    observer.lut = lut
                    observer.process(obs, gen)
                t_best = min(t_best, (time.perf_counter() - t0) / len(obs_list))
            best[sampling] = t_best
        report(f"sampling_cost {env_id} points={points} frames={len(obs_list)} raw_points={code.numel()} "
               f"masked={masked} background={background}",
               random_ms_per_frame=1e3 * best["random"], fps_ms_per_frame=1e3 * best["fps"],
               fps_extra_ms=1e3 * (best["fps"] - best["random"]), ratio=best["fps"] / best["random"])
        _one_frame_vs_sort(env_id, code, spec.num_groups, ObsConfig(points=points))


def _one_frame_vs_sort(env_id: str, code, num_groups: int, cfg) -> None:
    import torch

    from bagbc.sim.observe import _choose_one, _choose_rows

    n = code.numel()
    u = (torch.randperm(n, generator=torch.Generator().manual_seed(0)).float() / (1 << 24))[None]  # no ties
    key = (u[0] * (1 << 24)).long() * n + torch.arange(n)
    code = code.long()[None]
    args = (num_groups, cfg.points, cfg.per_group, cfg.masked)
    one = lambda: _choose_one(code[0], key, *args)  # noqa: E731
    rows = lambda: _choose_rows(code, u, *args)  # noqa: E731
    assert all(torch.equal(a, b) for a, b in zip(one(), rows()))
    t = {}
    for name, f in (("one_frame", one), ("sorted", rows), ("one_frame", one), ("sorted", rows)):
        t0 = time.perf_counter()
        for _ in range(50):
            f()
        t[name] = min(t.get(name, float("inf")), (time.perf_counter() - t0) / 50)
    report(f"random_choice {env_id} points={cfg.points} raw_points={n}", one_frame_ms=1e3 * t["one_frame"],
           full_sort_ms=1e3 * t["sorted"], speedup=t["sorted"] / t["one_frame"])


def main() -> None:
    for env_id in ENVS:
        _measure(env_id)


if __name__ == "__main__":
    from common import bench_args

    bench_args(__doc__)
    os.environ["BAGBC_PROGRESS"] = "0"
    main()
