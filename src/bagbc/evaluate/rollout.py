"""Rolling a policy out: N envs, a queue of episode seeds, one batched policy call per step.

The envs make frames with the Policy's observation step where they live (worker processes), and
the Policy acts on the batch here (:meth:`bagbc.policy.Policy.act_frames`): the path a user's own
loop takes through :meth:`~bagbc.policy.Policy.act`."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import torch

from bagbc.evaluate.envs import ProcessEnvs
from bagbc.policy import EnvSpec, Policy


def _new_episode(index: int, seed: int, obj: str, video: bool) -> dict:
    """The record of an episode just reset: what results.json keeps of it, filled step by step."""
    return {"index": index, "seed": int(seed), "object": obj, "return": 0.0, "length": 0, "success_once": False,
            "success_at_end": False, "spread": [], "video": [] if video else None}


def _record_step(ep: dict, r: dict, spread: float, max_steps: int, until_success: bool,
                 dropout_spread: float | None = None) -> bool:
    """One env step into its episode's record; True when the episode ends with it (the step limit,
    or with ``until_success`` its first success)."""
    ep["return"] += r["reward"]
    ep["length"] += 1
    ep["success_once"] |= r["success"]
    ep["success_at_end"] = r["success"]
    ep["spread"].append(spread)
    if dropout_spread is not None:
        ep.setdefault("dropout_spread", []).append(dropout_spread)
    if ep["video"] is not None and "image" in r:
        ep["video"].append(r["image"])
    if ep["length"] >= max_steps or (until_success and r["success"]):
        ep["disagreement"] = float(np.mean(ep["spread"]))
        for k in ("spread", "dropout_spread"):  # per step, 4 digits (results.json)
            if k in ep:
                ep[k] = [float(f"{v:.4g}") for v in ep[k]]
        return True
    return False


def _act(policy: Policy, frames: list[dict], dropout_samples: int, step: int):
    """One policy call on the active envs' frames: (actions, the members' spread, the dropout
    spread or None), as numpy, one row per env."""
    batch = {key: torch.from_numpy(np.concatenate([f[key] for f in frames]))
             for key in frames[0]}  # a point cloud's arrays, or a state
    # a caller's own policy (DAgger's recorder) takes the frames alone
    out = policy.act_frames(batch, dropout_samples, step=step) if dropout_samples else policy.act_frames(batch)
    norm = lambda t: t.float().norm(dim=-1).cpu().numpy()  # noqa: E731
    return (out["action"].float().cpu().numpy(), norm(out["spread"]),
            norm(out["dropout_spread"]) if dropout_samples else None)


def run_episodes(
    policy: Policy,
    spec: EnvSpec,
    seeds: list[int],
    num_envs: int = 1,
    video_first: int = 0,
    on_episode: Callable[[dict], None] | None = None,
    until_success: bool = False,
    objects: list[int] | None = None,
    dropout_samples: int = 0,
) -> tuple[list[dict], dict]:
    """Returns (one dict per episode in seed order, timing). With ``until_success`` an episode ends
    at its first success (success once is then final; the rest of the episode would cost render
    time and change nothing the challenge counts). ``objects``: per episode, the index of its object
    in the split (balanced evaluation); None: the env draws it from the episode seed.
    ``dropout_samples`` K >= 2: each episode also records, per step, the norm of the action's std
    over K passes with dropout on (``dropout_spread``; the actions are the same either way)."""
    num_envs = max(1, min(num_envs, len(seeds)))
    if objects is not None and len(objects) != len(seeds):
        raise ValueError("objects must name one object per episode seed")
    envs = ProcessEnvs(spec, num_envs, render_first=min(video_first, num_envs) if video_first else 0)
    pending = [(k, s, None if objects is None else objects[k]) for k, s in enumerate(seeds)]
    active: dict[int, dict] = {}  # env -> its episode's record; frames: env -> its last observed frame
    frames: dict[int, dict] = {}
    results: dict[int, dict] = {}
    steps_done, t_policy, t0 = 0, 0.0, time.perf_counter()

    def start(i: int) -> None:
        k, seed, obj = pending.pop(0)
        out = envs.reset(i, seed, obj)
        policy.check(out["action_dim"], out["layout"], out["control_mode"])
        frames[i] = out["frame"]
        active[i] = _new_episode(k, seed, out["object"], bool(video_first and k < video_first and i < video_first))

    try:
        for i in range(num_envs):
            if pending:
                start(i)
        while active:
            ids = sorted(active)
            tp = time.perf_counter()
            actions, spread, mc = _act(policy, [frames[i] for i in ids], dropout_samples, steps_done)
            t_policy += time.perf_counter() - tp
            res = envs.step({i: actions[j] for j, i in enumerate(ids)})
            steps_done += len(ids)
            for j, i in enumerate(ids):
                frames[i] = res[i]["frame"]
                if _record_step(active[i], res[i], float(spread[j]), spec.max_steps, until_success,
                                None if mc is None else float(mc[j])):
                    ep = active.pop(i)
                    results[ep["index"]] = ep
                    if on_episode is not None:
                        on_episode(ep)
                    if pending:
                        start(i)
    finally:
        envs.close()
    wall = time.perf_counter() - t0
    timing = {"env_steps": steps_done, "seconds": wall, "policy_seconds": t_policy}
    return [results[k] for k in sorted(results)], {**timing, "steps_per_s": steps_done / max(wall, 1e-9)}
