"""How often the mobile tasks' experts succeed, per task and split (no rendering, no recording).

    python benchmarks/mobile_expert_check.py [--tasks chair bucket] [--splits train test] [--seeds 0-19] [-v]

Episode seeds of each split (``--seeds 0-19``: 0..19); prints successes, episode lengths, the
share of still steps (every number of the action but the grippers' within 0.01 of 0) and, with
``-v``, one line per episode (the object, success, steps, what the task's info ends with).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

TASKS = {"chair": "BagbcPushChair-v1", "bucket": "BagbcMoveBucket-v1"}
GRIPPERS = [7, 15]


class ActionLog(gym.Wrapper):
    """Keeps the actions of the current episode."""

    def reset(self, **kw):
        self.actions = []
        return super().reset(**kw)

    def step(self, action):
        self.actions.append(np.asarray(action, dtype=np.float32).reshape(-1))
        return super().step(action)


def seed_range(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    ap.add_argument("--splits", nargs="+", default=["train", "test"])
    ap.add_argument("--seeds", type=seed_range, default=seed_range("0-19"))
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args()

    from bagbc.envs.make import make_env
    from bagbc.tasks import get_task

    for short in args.tasks:
        task = get_task(TASKS[short])
        for split in args.splits:
            env = ActionLog(make_env(task.env_id, obs_mode="none", control_mode=task.expert_control_mode,
                                     env_kwargs={"split": split}))
            ok, lengths, still, steps, failed, t0 = 0, [], 0, 0, [], time.time()
            for seed in args.seeds:
                res = task.expert(env, seed=seed)
                good = res != -1 and bool(res[-1]["success"].item())
                ok += good
                n = int(env.unwrapped.elapsed_steps[0])
                lengths.append(n)
                acts = np.stack(env.actions) if env.actions else np.zeros((0, 20))
                moving = np.delete(acts, GRIPPERS, axis=1)
                still += int((np.abs(moving).max(1) < 0.01).sum())
                steps += len(acts)
                if not good:
                    failed.append(seed)
                if args.verbose:
                    info = res[-1] if res != -1 else {}
                    text = " ".join(f"{k}={float(v[0]):.3f}" for k, v in info.items() if k != "success")
                    print(f"  {split} seed {seed} {task.episode_object(env)}: {'ok  ' if good else 'FAIL'} {n} steps "
                          f"{text}", flush=True)
            env.close()
            print(f"{task.env_id} {split}: {ok}/{len(args.seeds)} succeeded (failed seeds {failed}), length "
                  f"mean {np.mean(lengths):.0f} min {min(lengths)} max {max(lengths)} steps, still steps "
                  f"{still}/{steps} ({100 * still / max(steps, 1):.1f}%) ({time.time() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
