"""The cheap gauge of whether cabinet demonstrations can be cloned at all: a privileged-state learner.

ManiSkill3's own state-based BC recipe (an MLP 256-256, Adam 3e-4, batch 1024, MSE on the raw
actions, 10k iterations) given the privileged state (agent qpos/qvel, tool pose, the handle's
position, the target part's pose and its open fraction: what a point cloud can only show), trained
on expert demonstrations of the training cabinets and rolled out on training and validation
cabinets. If this learner cannot clone the expert, a point-cloud learner will not either.

    python benchmarks/cabinet_state_gauge.py [--task drawer] [--demos 80] [--iters 10000] [--noise 0]
                                             [--standardise] [--episodes 20] [--splits train val]
                                             [--align-scale 1] [--max-steps N] [--seed 0]
                                             [--dagger-rounds 0] [--dagger-episodes 20]
                                             [--expert-drives none ...] [--relative [both|world|tool]]

Evaluation episode seeds 1000000.. (none in the demonstrations, which use 0..). Prints the
successes per split, and by the target handle's height (below 0.15 m or not), with how the
failures failed (``cabinet_failures.failure_mode``): opened the part 30% or more, short of
success (partial); else never within 3 cm of the handle (far), there but never closed the gripper
there (noclose), or closed there and opened the part < 30% (nopull). Where a point-cloud learner
fails on low handles and this learner does not, the point cloud is short; where both do, the
demonstrations are.

``--dagger-rounds R``: DAgger with the expert (it is a function of the state, so it can label any
state): after the first training, R rounds of ``--dagger-episodes`` learner episodes on training
cabinets (seeds 500000..), every visited state labelled with the expert's action and added to the
frames, each round followed by ``--iters`` more training of the same net. Its control: the same
total of iterations without DAgger (``--iters`` x (R + 1)).

``--expert-drives PART ...``: which part of the closed loop the learner fails at. Each PART is an
evaluation of the same trained learner on the same episodes with the expert computing some of
the action: ``none`` (the learner alone), ``gripper`` (the expert's gripper, the learner's arm),
``rotation`` or ``translation`` (the expert's turn or move, the learner the rest), ``approach``
(the expert until the tool is within NEAR of the handle, the learner from then on) and ``grasp``
(the learner until then, the expert from then on).

``--relative [both|world|tool]``: the state gains the handle's position relative to the tool (in
the world frame, in the tool's own frame, or both): what the expert's law is a function of, given
to the learner instead of left for it to compute from the absolute positions and the quaternion.
"""

from __future__ import annotations

import argparse
import collections
import time
from collections import Counter

import numpy as np
import torch

from cabinet_failures import NEAR, TASKS, target, watch

#: What the expert computes in an evaluation, as a mask of the action (translation 0-2, rotation 3-5,
#: gripper 6), or a phase: the expert before the tool first comes within NEAR of the handle, or after.
PARTS = {"none": [], "gripper": [6], "rotation": [3, 4, 5], "translation": [0, 1, 2],
         "approach": "before", "grasp": "after"}


def relative(env) -> np.ndarray:
    """The handle minus the tool centre, in the world frame and in the tool's frame (6,)."""
    from transforms3d.quaternions import quat2mat

    u = env.unwrapped
    d = (u.handle_position() - u.agent.tcp.pose.p)[0].cpu().numpy().astype(np.float64)
    R = quat2mat(u.agent.tcp.pose.q[0].cpu().numpy())
    return np.concatenate([d, R.T @ d]).astype(np.float32)


def mixed(learner, expert_action, scene, part: str):
    """``act(obs)`` for :func:`watch`: the learner's action with the expert's on ``PARTS[part]``."""
    how, reached = PARTS[part], [False]

    def act(obs):
        a = learner(obs)
        if not how:
            return a
        s = scene.read()
        e = torch.as_tensor(expert_action(s))[None]
        if isinstance(how, list):
            a = a.clone()
            a[:, how] = e[:, how]
            return a
        reached[0] |= float(np.linalg.norm(s["tcp_p"] - s["handle"])) < NEAR
        return e if reached[0] == (how == "after") else a

    return act


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", choices=list(TASKS), default="drawer")
    ap.add_argument("--demos", type=int, default=80)
    ap.add_argument("--iters", type=int, default=10000)
    ap.add_argument("--noise", type=float, default=0.0, help="std of the executed-action noise (DART)")
    ap.add_argument("--standardise", action="store_true", help="standardise the state (default: raw)")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--splits", nargs="+", default=["train", "val"])
    ap.add_argument("--align-scale", type=float, default=1.0,
                    help="scale the expert's alignment tolerances (ALIGN_TOL, ROT_TOL) for its demonstrations: "
                         "how sharply it moves in from the pre-grasp point as the tool lines up")
    ap.add_argument("--dagger-rounds", type=int, default=0,
                    help="DAgger with the expert: rounds of learner rollouts on training cabinets, each visited "
                         "state labelled by the expert and added to the frames, then --iters more training")
    ap.add_argument("--dagger-episodes", type=int, default=20, help="learner episodes per DAgger round")
    ap.add_argument("--expert-drives", nargs="+", default=["none"], choices=list(PARTS),
                    help="evaluations with the expert computing part of the action (see above)")
    ap.add_argument("--relative", nargs="?", const="both", choices=["both", "world", "tool"], default=None,
                    help="add the handle's position relative to the tool to the state: in the world frame, in the "
                         "tool's frame, or both (the default of a bare --relative)")
    ap.add_argument("--seed", type=int, default=0,
                    help="training seed (torch: the net's initialisation and batches; the demonstrations do not change)")
    ap.add_argument("--max-steps", type=int, default=None,
                    help="evaluation episodes' step limit (default: the task's, 400 drawer / 500 door steps)")
    args = ap.parse_args()

    import bagbc.envs  # noqa: F401  (registers the cabinets)
    from bagbc.envs import cabinet_expert
    from bagbc.envs.cabinet_expert import CONTROL_MODE, CabinetScene, expert_action
    from bagbc.envs.make import make_env
    from bagbc.streams import action_noise_rng
    from bagbc.tasks import get_task

    task = TASKS[args.task]
    cabinet_expert.ALIGN_TOL *= args.align_scale  # read by expert_action at every call
    cabinet_expert.ROT_TOL *= args.align_scale
    limit = get_task(task).step_limit  # the task's own limit, declared once with its class (400 / 500)
    def observed(env, obs) -> np.ndarray:
        """The learner's input: the env's state vector, with --relative the handle relative to the tool."""
        o = obs[0].cpu().numpy()
        if not args.relative:
            return o
        r = relative(env)
        return np.concatenate([o, {"both": r, "world": r[:3], "tool": r[3:]}[args.relative]])

    torch.manual_seed(args.seed)  # here, where rows 11-21 of the README's diagnostics seeded it (as 0)
    env = make_env(task, obs_mode="state", control_mode=CONTROL_MODE, env_kwargs={"split": "train"})
    states, actions, kept, seed, t0 = [], [], 0, 0, time.time()
    while kept < args.demos:
        obs, _ = env.reset(seed=seed)
        rng, scene, so, ac = action_noise_rng(seed), CabinetScene(env), [], []
        for _ in range(limit):
            a = expert_action(scene.read())
            so.append(observed(env, obs))
            ac.append(a)
            done = a.copy()
            if args.noise:
                done[:-1] += rng.normal(0.0, args.noise, len(a) - 1).astype(np.float32)
            obs, _, _, _, info = env.step(torch.as_tensor(np.clip(done, -1, 1)[None]))
            if info["success"].item():
                break
        if info["success"].item():
            states += so
            actions += ac
            kept += 1
        seed += 1
    S, A = torch.tensor(np.array(states)), torch.tensor(np.array(actions))
    print(f"{kept} demonstrations from {seed} seeds, {len(S)} frames, {time.time() - t0:.0f} s", flush=True)
    mu, sd = (S.mean(0), S.std(0).clamp(min=1e-3)) if args.standardise else (torch.zeros(S.shape[1]), torch.ones(S.shape[1]))
    net = torch.nn.Sequential(torch.nn.Linear(S.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256),
                              torch.nn.ReLU(), torch.nn.Linear(256, A.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=3e-4)

    def learner(obs, env):
        return net((torch.as_tensor(observed(env, obs))[None] - mu) / sd)

    def fit() -> float:
        for _ in range(args.iters):
            idx = torch.randint(0, len(S), (1024,))
            loss = ((net((S[idx] - mu) / sd) - A[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        return loss.item()

    print(f"final training loss {fit():.5f}, {time.time() - t0:.0f} s", flush=True)
    for r in range(args.dagger_rounds):  # the learner drives; the expert labels every state it visits
        so, ac, won = [], [], 0
        for i in range(args.dagger_episodes):
            obs, _ = env.reset(seed=500_000 + r * args.dagger_episodes + i)  # apart from demos and evaluation
            scene = CabinetScene(env)

            def label(o, scene=scene) -> None:
                so.append(observed(env, o))
                ac.append(expert_action(scene.read()))

            won += watch(env, obs, lambda o: learner(o, env), limit, on_step=label)["success"]
        S, A = torch.cat([S, torch.tensor(np.array(so))]), torch.cat([A, torch.tensor(np.array(ac))])
        loss = fit()  # the same net, trained on the frames so far for --iters more
        print(f"dagger round {r}: {args.dagger_episodes} learner episodes ({won} successful), {len(so)} frames "
              f"labelled by the expert, {len(S)} in all; training loss {loss:.5f}, {time.time() - t0:.0f} s", flush=True)
    for part in args.expert_drives:
        for split in args.splits:
            evaluate(task, split, args.episodes, args.max_steps or limit, mixed_with=part, learner=learner)


def evaluate(task: str, split: str, episodes: int, max_steps: int, mixed_with: str, learner) -> None:
    """Roll the learner (with the expert on ``mixed_with``) out on ``episodes`` seeds 1000000.. of
    ``split`` and print the successes and failure modes, in all and by handle height."""
    from bagbc.envs.cabinet_expert import CONTROL_MODE, CabinetScene, expert_action
    from bagbc.envs.make import make_env

    ev = make_env(task, obs_mode="state", control_mode=CONTROL_MODE, env_kwargs={"split": split})
    modes = collections.defaultdict(list)  # handle height -> each episode's failure mode
    for i in range(episodes):
        height = target(ev, 1_000_000 + i)["height"]
        obs, _ = ev.reset(seed=1_000_000 + i)
        act = mixed(lambda o: learner(o, ev), expert_action, CabinetScene(ev), mixed_with)
        modes[height].append(watch(ev, obs, act, max_steps)["mode"])
    every = [m for ms in modes.values() for m in ms]
    who = "" if mixed_with == "none" else f" (expert drives: {mixed_with})"
    print(f"{task} {split}{who}: {every.count('ok')}/{episodes} ({dict(Counter(every))})", flush=True)
    for height in sorted(modes):
        ms = modes[height]
        print(f"  {height}: {ms.count('ok')}/{len(ms)} ({dict(Counter(ms))})", flush=True)


if __name__ == "__main__":
    main()
