"""Issue 16: env steps/s of the mobile dual-arm tasks with point-cloud observations, through
bagbc's env factory (``make_observed_env``: the robot's 128x128 head camera, bagbc's fast
rendering unless BENCH_RENDER=full, 1200 points, the Observer's downsampling included), holding
still in ``pd_joint_delta_pos`` for ``STEPS`` steps after one reset (seed 0); also each mask's
points in the first frame.

    PYTHONPATH=src OMP_NUM_THREADS=1 nice -n 19 python benchmarks/bench_mobile.py
"""

from __future__ import annotations

import os
import time

from common import report

ENVS = ("BagbcPushChair-v1", "BagbcMoveBucket-v1")
STEPS = int(os.environ.get("BENCH_MOBILE_STEPS", "200"))
RENDER = os.environ.get("BENCH_RENDER", "fast")


def measure(env_id: str) -> None:
    import numpy as np
    import torch

    from bagbc.sim.observe import ObsConfig
    from bagbc.sim.quiet import quiet_maniskill
    from bagbc.envs.scene import make_observed_env
    from bagbc.tasks import get_task

    quiet_maniskill()
    groups = get_task(env_id).groups
    env, observer = make_observed_env(env_id, ObsConfig(render=RENDER), groups, control_mode="pd_joint_delta_pos")
    try:
        obs, _ = env.reset(seed=0)
        observer.reset(obs)
        hold = np.zeros(env.action_space.shape, dtype=np.float32)
        frame = observer.process(obs)
        counts = {name: int((frame["group"][0] == k).sum()) for k, name in enumerate(groups.names)}
        t0 = time.perf_counter()
        for _ in range(STEPS):
            observer.process(env.step(hold)[0])
        dt = time.perf_counter() - t0
        report(f"mobile/{env_id}", render=RENDER, steps_per_s=STEPS / dt, load1=os.getloadavg()[0],
               **{f"points_{k}": v for k, v in counts.items()}, state=int(torch.as_tensor(frame["state"]).shape[1]))
    finally:
        env.close()


def main() -> None:
    for env_id in ENVS:
        measure(env_id)


if __name__ == "__main__":
    from common import bench_args

    bench_args(__doc__)
    main()
