"""How PushCube policies fail: each episode of a policy, the way ``bagbc eval`` plays it, sorted
into what happened (no success criterion but ManiSkill3's).

- ``success``: the cube reached the goal region within the step limit;
- ``stall``: the gripper never came below 5 cm (it starts at ~15 cm): the policy sat at the start
  pose, the failure that the expert's still first frames teach (``bagbc convert --drop-idle-start``);
- ``no push``: it came down, but moved the cube less than 3 cm;
- ``short``: it pushed the cube (>= 3 cm), not into the goal region.

    python benchmarks/pushcube_failures.py RUN [RUN ...] [--episodes 50] [--seeds 1] [--max-steps 100]

The episodes are ``bagbc eval``'s for the same ``--episodes``, ``--seeds`` (round r: seeds
1000000 (r + 1) + i) and step limit, so the success counts match its results.json. Prints one line per
run and writes nothing.
"""

from __future__ import annotations

import argparse

import numpy as np

KINDS = ("success", "stall", "no push", "short")


def classify(run: str, episodes: int, seed_round: int, max_steps: int) -> dict[str, int]:
    from bagbc.evaluate.evaluate import episode_seeds
    from bagbc.policy import Policy

    policy = Policy.load(run, device="cpu")
    env = policy.make_env(max_steps=max_steps)
    base = env.unwrapped
    counts = dict.fromkeys(KINDS, 0)
    try:
        for seed in episode_seeds([seed_round], episodes)[seed_round]:
            obs, _ = env.reset(seed=seed)
            policy.reset(obs, seed=seed)
            start = base.obj.pose.p[0, :2].numpy().copy()
            lowest, success = np.inf, False
            for _ in range(max_steps):
                obs, _, _, _, info = env.step(policy.act(obs))
                lowest = min(lowest, float(base.agent.tcp.pose.p[0, 2]))
                if bool(info["success"]):
                    success = True
                    break
            moved = float(np.linalg.norm(base.obj.pose.p[0, :2].numpy() - start))
            kind = "success" if success else "stall" if lowest > 0.05 else "no push" if moved < 0.03 else "short"
            counts[kind] += 1
    finally:
        env.close()
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run, checkpoint or model folders of PushCube-v1 policies")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seeds", type=int, default=1, help="the seed round (bagbc eval --seeds R)")
    ap.add_argument("--max-steps", type=int, default=100)
    a = ap.parse_args()
    for run in a.runs:
        c = classify(run, a.episodes, a.seeds, a.max_steps)
        print(f"{run}: " + ", ".join(f"{k} {c[k]}" for k in KINDS) + f" (of {a.episodes})", flush=True)


if __name__ == "__main__":
    main()
