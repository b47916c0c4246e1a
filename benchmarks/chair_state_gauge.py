"""The cheap gauge of whether the chair expert's demonstrations can be cloned: a privileged-state learner.

The chairs' point-cloud learners push 2-4 of 40 chairs where the expert succeeds on all (README,
the mobile tasks). This asks whether the demonstrations are the limit, as the cabinets' gauge
(benchmarks/cabinet_state_gauge.py) did: ManiSkill3's state BC recipe (``bagbc train --preset
state-mlp``: an MLP 256-256, Adam 3e-4, batch 1024, 10k iterations) on the privileged state
(``bagbc convert --obs.mode state``: the robot's joints, both hands' poses, the chair's root pose
and velocity, the seat's pose, the point the expert grips and the target, and what the expert's
rule computes from them in the base's frame: the grip from the base and from the left tool, the
chair's offset to the target: everything the rule reads but the chair's shape), rolled out on
training and validation chairs.

    python benchmarks/chair_state_gauge.py [--out chair-gauge] [--raw DEMOS.h5] [--demos 100]
                                           [--noise 0] [--grasp-depth 0.03] [--iters 10000] [--seed 0]
                                           [--episodes 20]
                                           [--splits train val] [--expert-drives none ...]
    python benchmarks/chair_state_gauge.py --policy RUN [--out chair-gauge] [--episodes 20] ...

Stages, each reused on a re-run: collect ``--demos`` expert demonstrations on training chairs
(``bagbc collect``, ``--noise``: DART's std on the executed actions, grippers excluded; or take
``--raw``, an existing collection such as the study's mobile-study/demos/...; ``--grasp-depth``:
the expert's grip this far below the back's top edge, chair_expert.GRASP_DEPTH, for the collection
and the evaluations' expert alike; a new value wants a new ``--out``), convert them to states,
train. Then each ``--expert-drives`` part is an evaluation of the same learner on the
same episodes (seeds 1000000..) with the expert computing part of each action: ``none`` (the
learner alone), ``gripper`` (the expert's left gripper: when to close), ``arm`` (the expert's left
arm), ``base`` (the expert's base velocities), ``approach`` (the expert until the hand first holds
the back, the learner from then on) or ``carry`` (the learner until then, the expert after).

``--policy RUN`` skips the collection, conversion and training and gauges that trained run instead
(any chair learner: a point-cloud one of the study's, say, mobile-study/runs/chair/single-s0), on the
same episodes with the same parts and counts, so that its failures are told apart from the state
learner's.

Prints, per split and part: successes (Wilson 95% interval), episodes in which the hand ever held
the back (the expert's own test: fingers closed on something, the tool within 4 cm of the grip),
the median closest approach of the tool to the grip, and the episodes whose fingers closed on
nothing (an early close: the learner shut the hand above or beside the back). Writes
OUT/gauge.json (appended: one line per evaluation).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from common import Stages, run_study

TASK = "BagbcPushChair-v1"
#: The left (gripping) arm, its gripper and the base in the 20-number action (mobile_robot's layout).
PARTS = {"none": [], "gripper": [7], "arm": list(range(7)), "base": [17, 18, 19],
         "approach": "before", "carry": "after"}


def held(s: dict) -> bool:
    """The expert's own test of a grasp (chair_expert.is_holding)."""
    from bagbc.envs.chair_expert import is_holding

    return is_holding(s)


def mixed_action(learner: np.ndarray, expert, part: str, ever_held: bool) -> np.ndarray:
    """The action of one step: the learner's (20,), with the expert's (``expert()``, computed only
    when used) for the ``part`` (:data:`PARTS`); the phases switch at the first hold (``ever_held``)."""
    mask = PARTS[part]
    if mask == "before" and not ever_held or mask == "after" and ever_held:
        return expert()
    a = learner.copy()
    if isinstance(mask, list) and mask:
        a[mask] = expert()[mask]
    return a


def rollout(policy, env, seed: int, part: str, max_steps: int) -> dict:
    """One episode of the learner with the expert computing ``part`` of each action."""
    import torch

    from bagbc.envs.chair_expert import EMPTY_Q, expert_action, grasp_error, read_state

    obs, _ = env.reset(seed=seed)
    policy.reset(obs, seed=seed)
    ever_held, closest, empty_close, success = False, np.inf, False, False
    for _ in range(max_steps):
        s = read_state(env)
        ever_held |= held(s)
        a = mixed_action(policy.act(obs)[0].cpu().numpy(), lambda: expert_action(s), part, ever_held)
        closest = min(closest, float(np.linalg.norm(grasp_error(s))))
        empty_close |= s["finger"] <= EMPTY_Q
        obs, _, _, _, info = env.step(torch.as_tensor(a[None]))
        if bool(info["success"].item()):
            success = True
            break
    return dict(seed=seed, object=env.unwrapped.bagbc_object_id[0], success=success, held=ever_held,
                closest=closest, empty_close=bool(empty_close))


def train_state_learner(args, out: Path) -> tuple[Path, Path]:
    """Collect (or take ``--raw``), convert to states and train the privileged-state learner, each
    stage reused on a re-run; the run's folder and the demonstrations it learnt from."""
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.errors import UserError
    from bagbc.sim.observe import ObsConfig
    from bagbc.stages import train_unless_done
    from bagbc.train.config import TrainConfig

    timed = Stages("gauge", out / "timings.jsonl")
    raw = args.raw or out / "demos" / f"{TASK}.h5"
    timed("collect", raw.exists(), lambda: collect(CollectConfig(
        env=TASK, episodes=args.demos, out=raw.parent, split="train", action_noise=args.noise)))
    if args.raw is None:  # a reused collection must be the one asked for
        made = json.loads(raw.with_suffix(".json").read_text()).get("bagbc_collect", {}).get("action_noise", 0.0)
        if made != args.noise:
            raise UserError(f"{raw} was collected with --noise {made}, not {args.noise}: give another --out")
    data = out / "data"
    timed("convert", (data / "manifest.json").exists(), lambda: convert(ConvertConfig(
        raw=raw, out=data, obs=ObsConfig(mode="state"), overwrite=True)))
    run = out / f"run-s{args.seed}"
    cfg = TrainConfig(data=[data], preset="state-mlp", steps=args.iters, seed=args.seed, out=run, overwrite=True)
    train_unless_done(cfg, replace=False, runner=lambda n, done, fn: timed("train", done, fn))
    return run, raw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("chair-gauge"))
    ap.add_argument("--raw", type=Path, default=None, help="an existing collection (.h5) instead of collecting")
    ap.add_argument("--demos", type=int, default=100)
    ap.add_argument("--noise", type=float, default=0.0, help="DART's std on the executed actions (collection)")
    ap.add_argument("--grasp-depth", type=float, default=None,
                    help="the expert's grip below the back's top edge (m; default chair_expert.GRASP_DEPTH)")
    ap.add_argument("--policy", type=Path, default=None,
                    help="gauge this trained chair run (a folder bagbc train wrote) instead of training one")
    ap.add_argument("--iters", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--max-steps", type=int, default=200, help="the task's own limit")
    ap.add_argument("--splits", nargs="+", default=["train", "val"], choices=["train", "val", "test"])
    ap.add_argument("--expert-drives", nargs="+", default=["none"], choices=list(PARTS))
    args = ap.parse_args()

    import bagbc.envs  # noqa: F401  (registers the chairs)
    from bagbc import Policy
    from bagbc.envs import chair_expert
    from bagbc.errors import UserError
    from bagbc.stats import wilson_interval

    if args.grasp_depth is not None:
        if not 0.0 <= args.grasp_depth < 0.1:
            raise UserError(f"--grasp-depth {args.grasp_depth}: give metres in [0, 0.1)")
        chair_expert.GRASP_DEPTH = args.grasp_depth  # read at every call, so the expert's rule changes here
    if args.raw is not None and not args.raw.exists():
        raise UserError(f"--raw {args.raw}: no such file")
    if args.policy is not None and args.raw is not None:
        raise UserError("--policy gauges a trained run, --raw trains one: give one of them")
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    run, raw = (args.policy, None) if args.policy is not None else train_state_learner(args, out)
    policy = Policy.load(run, device="cpu")
    if TASK not in policy.tasks:
        raise UserError(f"--policy {run}: a policy of {', '.join(policy.tasks)}, not of {TASK}")
    policy.set_task(TASK)  # a multi-task learner (chair+bucket) acts for the chairs
    for split in args.splits:
        env = policy.make_env(max_steps=args.max_steps, split=split)
        for part in args.expert_drives:
            t0 = time.time()
            eps = [rollout(policy, env, 1_000_000 + i, part, args.max_steps) for i in range(args.episodes)]
            k = sum(e["success"] for e in eps)
            lo, hi = wilson_interval(k, len(eps))
            line = dict(run=str(run), raw=str(raw), noise=args.noise, grasp_depth=chair_expert.GRASP_DEPTH,
                        split=split, part=part, episodes=len(eps),
                        successes=k, ci95=[lo, hi], held=sum(e["held"] for e in eps),
                        empty_close=sum(e["empty_close"] for e in eps),
                        closest_median=float(np.median([e["closest"] for e in eps])),
                        seconds=time.time() - t0, per_episode=eps)
            print(f"[gauge] {split:5s} expert drives {part:8s}: {k}/{len(eps)} [{lo:.2f}, {hi:.2f}], held the back "
                  f"in {line['held']}, closed on nothing in {line['empty_close']}, closest to the grip "
                  f"{line['closest_median'] * 100:.1f} cm (median), {line['seconds']:.0f} s", flush=True)
            with open(out / "gauge.json", "a") as f:
                f.write(json.dumps(line) + "\n")
        env.close()


if __name__ == "__main__":
    run_study(main, "chair_state_gauge")
