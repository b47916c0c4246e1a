"""Evaluation episodes spread over Ray workers (each runs one CPU env and its own policy copy)."""

from __future__ import annotations

import numpy as np


def _episodes(state: dict, cfg_dict: dict, meta: dict, task: str, spec, seeds: list[int], threads: int,
              until_success: bool = False, objects: list[int] | None = None):
    import torch

    from bagbc.evaluate.rollout import run_episodes
    from bagbc.model import ModelConfig, make_model
    from bagbc.policy import Policy

    torch.set_num_threads(threads)
    model = make_model(ModelConfig.from_dict(cfg_dict))
    model.load_state_dict(state)
    return run_episodes(Policy(model, meta, task, "cpu"), spec, seeds, num_envs=1, until_success=until_success,
                        objects=objects)


def run_episodes_on_ray(address: str, policy, spec, seeds: list[int], on_episode=None, until_success: bool = False,
                        objects: list[int] | None = None):
    from bagbc.scale.cluster import ray_init

    ray = ray_init(address)
    workers = max(1, min(len(seeds), int(ray.cluster_resources().get("CPU", 1))))
    chunks = [list(c) for c in np.array_split(np.arange(len(seeds)), workers) if len(c)]
    model = policy.model
    state = ray.put({k: v.cpu() for k, v in model.state_dict().items()})
    remote = ray.remote(num_cpus=1, max_retries=2)(_episodes)
    refs = [remote.remote(state, model.cfg.to_dict(), policy.meta, policy.task, spec, [int(seeds[i]) for i in c], 1,
                          until_success, None if objects is None else [int(objects[i]) for i in c])
            for c in chunks]
    episodes, timing = [], {"env_steps": 0, "seconds": 0.0, "policy_seconds": 0.0}
    for ref in refs:
        eps, tm = ray.get(ref)
        for e in eps:
            if on_episode is not None:
                on_episode(e)
        episodes.extend(eps)
        timing["env_steps"] += tm["env_steps"]
        timing["policy_seconds"] += tm["policy_seconds"]
        timing["seconds"] = max(timing["seconds"], tm["seconds"])  # the workers ran side by side
    timing["steps_per_s"] = timing["env_steps"] / max(timing["seconds"], 1e-9)
    order = {s: i for i, s in enumerate(seeds)}
    episodes.sort(key=lambda e: order[e["seed"]])
    return episodes, timing
