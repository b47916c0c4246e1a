"""Which cabinets the study's learners fail on, and why the data may be short of them.

For each task of an unseen-object study folder (``benchmarks/unseen_study.py``'s ``--out``):

1. every evaluation episode of every finished run is matched to its target (the env reset at the
   episode's split and seed, as ``bagbc eval`` reset it: the cabinet must be the one results.json
   names), and the success rate is split by the target's handle kind, hinge side (doors), the
   cabinet's number of parts (drawers) and the handle's height; each run's rate over its three
   splits, then mean ± s.e. across runs (so episodes that several runs share are not counted as
   independent);
2. the expert, by the same attributes: of the seeds the collection tried (one process tries seeds
   0, 1, 2, ... in order: 0 to the last kept seed), how many it kept, and each attribute's share of
   the demonstrations;
3. how many points of each training frame land on the target handle (group 0 of the study's
   dataset), by handle kind: the baseline's quota is 50 per mask, a small handle fills less;
4. the episode limit: the lengths of the successful episodes (episodes end at success), and for
   shorter limits how many of those successes each would have cut and what share of the
   evaluations' env steps it would have saved (failed episodes run to the limit).

    python benchmarks/cabinet_failures.py [--study cabinet-study] [--tasks drawer door]

Prints tables and writes nothing. Costs one env reset per episode (no rendering): ~1 min.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

from common import run_study

TASKS = {"drawer": "BagbcOpenDrawer-v1", "door": "BagbcOpenDoor-v1"}
LOW = 0.15  # m: handles below this are the low ones (the table's top is at z = 0)
NEAR = 0.03  # m: the tool centre within this of the handle has reached it
CLOSED = 0.035  # m: a finger joint below this (of 0.04 open) has closed the gripper


def failure_mode(success: bool, nearest: float, closed: bool, opened: float) -> str:
    """How an episode ended, from what its rollout saw: ``ok``; ``partial`` (the part opened 30% or
    more, not to the success criterion: ``opened`` is the largest open fraction; a door can be
    pushed open by the fingers without a grasp); else ``far`` (the tool centre never came within
    NEAR of the handle: ``nearest`` is its closest, in m), ``noclose`` (it came there, the gripper
    never closed within NEAR of it) or ``nopull`` (it closed there, the part opened < 30%)."""
    if success:
        return "ok"
    if opened >= 0.3:
        return "partial"
    if nearest > NEAR:
        return "far"
    return "nopull" if closed else "noclose"


def watch(env, obs, act, max_steps: int, until_success: bool = True, on_step=None) -> dict:
    """One episode from ``obs`` (the reset's observation), ``act(obs)`` choosing each action, and what
    :func:`failure_mode` needs: success (once), the closest approach to the handle (its distance and
    the tool centre minus handle, world frame), whether the gripper closed within NEAR of the handle,
    the largest open fraction, the steps, the mode. ``on_step(obs)``: called before each action."""
    import torch

    u = env.unwrapped
    nearest, offset, closed, opened, success, steps = 9.0, None, False, 0.0, False, 0
    for steps in range(1, max_steps + 1):
        if on_step is not None:
            on_step(obs)
        with torch.no_grad():
            obs, _, _, _, info = env.step(act(obs))
        d = (u.agent.tcp.pose.p - u.handle_position())[0]
        dist = float(torch.linalg.norm(d))
        if dist < nearest:
            nearest, offset = dist, d.cpu().numpy()
        closed |= dist < NEAR and float(u.agent.robot.get_qpos()[0, -2:].mean()) < CLOSED
        opened = max(opened, float(info["open_fraction"][0]))
        success |= bool(info["success"].item())
        if success and until_success:
            break
    return {"success": success, "nearest": nearest, "offset": offset, "closed": closed, "opened": opened,
            "steps": steps, "mode": failure_mode(success, nearest, closed, opened)}


def target(env, seed: int) -> dict:
    """The episode's cabinet and the attributes of its target part, after a reset at ``seed`` (read
    as the expert reads the scene)."""
    from bagbc.envs.cabinet_expert import CabinetScene

    env.reset(seed=seed)
    s = CabinetScene(env).read()
    spec, part, z = s["spec"], s["part"], float(s["handle"][2])
    out = {"object": f"{spec.kind}-{spec.cabinet_id}", "handle": part.handle.kind,
           "height": f"handle below {LOW} m" if z < LOW else f"handle at {LOW} m or above"}
    if spec.kind == "door":
        out["hinge"] = f"hinge {part.hinge}"
    else:
        out["parts"] = f"{len(spec.parts)} part{'s' * (len(spec.parts) > 1)}"
    return out


def attributes(task: str) -> tuple[str, ...]:
    return ("handle", "hinge", "height") if task == "door" else ("handle", "parts", "height")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--study", type=Path, default=Path("cabinet-study"))
    ap.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    args = ap.parse_args(argv)

    import h5py

    from bagbc.errors import UserError
    from bagbc.envs.make import make_env
    from bagbc.sim.quiet import quiet_maniskill

    quiet_maniskill()
    report = {}
    for task in args.tasks:
        env_id = TASKS[task]
        runs = sorted(p for p in (args.study / "runs" / task).glob("*")
                      if [f for f in p.glob("eval/*/results.json") if not f.parent.name.startswith("offline-")])
        if not runs:
            raise UserError(f"no evaluated runs in {args.study / 'runs' / task}")
        envs, cache = {}, {}

        def target_of(split: str, seed: int) -> dict:
            if (split, seed) not in cache:
                if split not in envs:
                    envs[split] = make_env(env_id, obs_mode="none", env_kwargs={"split": split})
                cache[split, seed] = target(envs[split], seed)
            return cache[split, seed]

        # 1. the learners
        per_run = collections.defaultdict(list)  # (attribute, value) -> each run's success rate
        won, failed, limits = [], 0, set()  # successful episodes' lengths; failures (run to the limit)
        for run in runs:
            counts = collections.defaultdict(lambda: [0, 0])
            for f in sorted(run.glob("eval/*/results.json")):
                if f.parent.name.startswith("offline-"):
                    continue  # `eval --offline`: no episodes played
                res = json.loads(f.read_text())
                limits.add(int(res["max_steps"]))
                for e in res["episodes"]:
                    if e["success_once"]:
                        won.append(int(e["length"]))
                    else:
                        failed += 1
                    t = target_of(res["split"], int(e["seed"]))
                    if t["object"] != e["object"]:
                        raise UserError(f"{f}: episode seed {e['seed']} is {e['object']} there, {t['object']} here")
                    for a in attributes(task):
                        counts[a, t[a]][0] += bool(e["success_once"])
                        counts[a, t[a]][1] += 1
            for key, (s, n) in counts.items():
                per_run[key].append((s / n, n))
        print(f"\n{env_id}: success by target, {len(runs)} runs ({', '.join(r.name for r in runs)}), "
              "train + val + test episodes; mean ± s.e. across runs")
        print("| target | success | episodes a run |\n|---|---|---|")
        learners = {}
        for key in sorted(per_run):
            rates = np.array([r for r, _ in per_run[key]])
            se = rates.std(ddof=1) / np.sqrt(len(rates)) if len(rates) > 1 else float("nan")
            n = int(np.mean([n for _, n in per_run[key]]))
            learners[f"{key[1]}"] = {"mean": float(rates.mean()), "se": float(se), "episodes_per_run": n}
            print(f"| {key[1]} | {rates.mean():.2f} ± {se:.2f} | {n} |")

        # 2. the expert
        meta = json.loads((args.study / "demos" / env_id / f"{env_id}.json").read_text())
        kept = {int(e["reset_kwargs"]["seed"]) for e in meta["episodes"]}
        tried = collections.defaultdict(lambda: [0, 0])
        train_env = make_env(env_id, obs_mode="none", env_kwargs={"split": "train"})
        demo_kind = {}
        try:
            for seed in range(max(kept) + 1):
                t = target(train_env, seed)
                if seed in kept:
                    demo_kind[seed] = t["handle"]
                for a in attributes(task):
                    tried[a, t[a]][0] += seed in kept
                    tried[a, t[a]][1] += 1
        finally:
            train_env.close()
        print(f"\nthe expert: {len(kept)} demonstrations kept of {max(kept) + 1} seeds tried")
        print("| target | kept / tried | share of the demonstrations |\n|---|---|---|")
        expert = {}
        for key in sorted(tried):
            k, n = tried[key]
            expert[key[1]] = {"kept": k, "tried": n}
            print(f"| {key[1]} | {k}/{n} ({k / n:.2f}) | {k / len(kept):.2f} |")

        # 3. points on the handle
        points = collections.defaultdict(list)
        with h5py.File(args.study / "data" / env_id / "data.h5", "r") as h5:
            seeds, starts, lens = (h5[f"episodes/{k}"][:] for k in ("seed", "start", "length"))
            for seed, start, n in zip(seeds, starts, lens):
                if int(seed) in demo_kind:
                    g = h5["frames/group"][start:start + n]
                    points[demo_kind[int(seed)]].append(float((g == 0).sum(1).mean()))
        print("\npoints on the target handle per training frame (quota 50)")
        print("| handle | episodes | points a frame, mean over episodes |\n|---|---|---|")
        for kind in sorted(points):
            print(f"| {kind} | {len(points[kind])} | {np.mean(points[kind]):.1f} |")
        for e in envs.values():
            e.close()

        # 4. the episode limit
        limit, won = max(limits), np.array(won)
        steps = won.sum() + failed * limit
        print(f"\nthe episode limit ({limit} steps; {len(won)} successful, {failed} failed episodes): successes "
              f"ended at step {np.median(won):.0f} (median), {np.percentile(won, 90):.0f} (90%), {won.max()} (longest)")
        print("| limit | successes it would cut | env steps it would save |\n|---|---|---|")
        cuts = {}
        for cut in range(limit - 80, limit, 20):
            lost = int((won > cut).sum())
            saved = float((failed * (limit - cut) + np.clip(won - cut, 0, None).sum()) / steps)
            cuts[cut] = {"successes_cut": lost, "steps_saved": saved}
            print(f"| {cut} | {lost} of {len(won)} | {saved:.0%} |")
        report[task] = {"learners": learners, "expert": expert,
                        "handle_points": {k: float(np.mean(v)) for k, v in points.items()},
                        "limit": {"steps": limit, "success_lengths": won.tolist(), "failed": failed, "cuts": cuts}}
    return report


if __name__ == "__main__":
    run_study(main, "cabinet_failures")
