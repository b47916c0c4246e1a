"""How often the cabinet expert succeeds, per task and split (no rendering, no recording).

    python benchmarks/cabinet_expert_check.py [--tasks drawer door] [--splits train val test] [--episodes 20]

Episode seeds 0..N-1 of each split; prints successes and the mean episode length.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

TASKS = {"drawer": "BagbcOpenDrawer-v1", "door": "BagbcOpenDoor-v1"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    ap.add_argument("--splits", nargs="+", default=["train", "val", "test"])
    ap.add_argument("--episodes", type=int, default=20)
    args = ap.parse_args()

    from bagbc.envs.make import make_env
    from bagbc.tasks import get_task

    for short in args.tasks:
        task = get_task(TASKS[short])
        for split in args.splits:
            env = make_env(task.env_id, obs_mode="none", control_mode=task.expert_control_mode,
                           env_kwargs={"split": split})
            ok, lengths, t0 = 0, [], time.time()
            for seed in range(args.episodes):
                res = task.expert(env, seed=seed)
                ok += bool(res[-1]["success"].item())
                lengths.append(int(env.unwrapped.elapsed_steps[0]))
            env.close()
            print(f"{task.env_id} {split}: {ok}/{args.episodes} succeeded, mean length {np.mean(lengths):.0f} steps "
                  f"({time.time() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
