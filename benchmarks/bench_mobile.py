"""The mobile tasks' cameras, side by side: the task's one head camera against the panoramic rig
(three head cameras 120 degrees apart, ``--obs.rig panoramic``).

For chairs and buckets, the
expert drives ``EPISODES`` training episodes (seeds 0..) while bagbc's observer makes every frame
(1200 points, fast unlit rendering, the downsampling included); per rig: env steps/s (the env's
step and the observer's frame, not the expert's reading), each mask's mean points per frame, and
the share of frames in which the object and the target have no point at all; then the ratios.
The rigs alternate episode by episode, so that a change in the machine's load meets both.

    python benchmarks/bench_mobile.py            # BENCH_MOBILE_EPISODES=2 by default
"""

from __future__ import annotations

import os
import time

from common import report

ENVS = ("BagbcPushChair-v1", "BagbcMoveBucket-v1")
EPISODES = int(os.environ.get("BENCH_MOBILE_EPISODES", "2"))
RIGS = ("task", "panoramic")


def episode(env, observer, expert, seed: int, names) -> dict:
    """One expert episode observed frame by frame: seconds in env.step + observer, points per mask."""
    import numpy as np
    import torch

    obs, _ = env.reset(seed=seed)
    observer.reset(obs)
    counts, seconds = [], 0.0
    for _ in range(200):
        a = expert.expert_action(expert.read_state(env))
        t0 = time.perf_counter()
        obs, _, _, _, info = env.step(torch.as_tensor(np.asarray(a, dtype=np.float32)[None]))
        g = observer.process(obs)["group"][0]
        seconds += time.perf_counter() - t0
        counts.append([int((g == k).sum()) for k in range(len(names))])
        if bool(info["success"].item()):
            break
    return {"seconds": seconds, "counts": np.array(counts)}


def measure(env_id: str) -> None:
    import numpy as np

    from bagbc.envs import bucket_expert, chair_expert
    from bagbc.envs.scene import make_observed_env
    from bagbc.sim.observe import ObsConfig
    from bagbc.sim.quiet import quiet_maniskill
    from bagbc.tasks import get_task

    quiet_maniskill()
    groups = get_task(env_id).groups
    expert = chair_expert if env_id == "BagbcPushChair-v1" else bucket_expert
    envs = {rig: make_observed_env(env_id, ObsConfig(points=1200, rig=rig), groups, control_mode="pd_joint_delta_pos")
            for rig in RIGS}
    got = {rig: [] for rig in RIGS}
    try:
        for seed in range(EPISODES):
            for rig in RIGS:
                env, observer = envs[rig]
                got[rig].append(episode(env, observer, expert, seed, groups.names))
    finally:
        for env, _ in envs.values():
            env.close()
    figures = {}
    for rig in RIGS:
        counts = np.concatenate([e["counts"] for e in got[rig]])
        steps_per_s = len(counts) / sum(e["seconds"] for e in got[rig])
        figures[rig] = dict(steps_per_s=steps_per_s, frames=len(counts),
                            **{f"points_{n}": float(counts[:, k].mean()) for k, n in enumerate(groups.names)},
                            **{f"no_{n}_share": float((counts[:, k] == 0).mean()) for k, n in enumerate(groups.names[:2])})
        report(f"mobile/{env_id} rig={rig} points=1200", **figures[rig])
    obj, target = groups.names[0], groups.names[1]
    report(f"mobile/{env_id} ratio panoramic_vs_task", steps_per_s=figures["panoramic"]["steps_per_s"] / figures["task"]["steps_per_s"],
           **{f"points_{n}": figures["panoramic"][f"points_{n}"] / max(figures["task"][f"points_{n}"], 1e-9)
              for n in (obj, target)})


def main() -> None:
    for env_id in ENVS:
        measure(env_id)


if __name__ == "__main__":
    from common import bench_args

    bench_args(__doc__)
    main()
