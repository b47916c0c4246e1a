"""A task declared in this file, with a trivial scripted expert, goes through the whole flow:
collect -> convert -> train 5 steps -> evaluate one episode, every stage asking the registry."""

from __future__ import annotations

import json

import numpy as np
import torch
from mani_skill.envs.tasks.tabletop.push_cube import PushCubeEnv
from mani_skill.utils.registration import register_env

from bagbc.registry import FALLBACK_GROUPS, register_task
from bagbc.sim.groups import ROBOT, GroupSpec
from bagbc.tasks import expert_env_ids, get_task

TOY = "BagbcTestToyPush-v1"


def hold_still(env, seed=None):
    """The toy's expert: hold the arm where it starts for three steps (the toy task always succeeds)."""
    env.reset(seed=seed)
    qpos = env.unwrapped.agent.robot.get_qpos()[0, :7].cpu().numpy()
    action = np.concatenate([qpos, [0.04]]).astype(np.float32)
    for _ in range(3):
        res = env.step(action)
    return res


@register_task(TOY, expert=hold_still, groups=GroupSpec(("cube", "robot"), (("cube",), ROBOT)),
               object_name=lambda env: "toy-cube")
@register_env(TOY, max_episode_steps=10)
class ToyPushEnv(PushCubeEnv):
    def evaluate(self):
        info = super().evaluate()
        info["success"] = torch.ones_like(info["success"])
        return info


def test_the_declaration_is_what_every_stage_sees():
    task = get_task(TOY)
    assert task.expert is hold_still and task.groups.names == ("cube", "robot") and task.splits == ()
    assert TOY in expert_env_ids()
    assert get_task("BagbcOpenDrawer-v1").splits == ("train", "val", "test")
    assert get_task("BagbcOpenDrawer-v1").expert_control_mode == "pd_ee_delta_pose"
    unknown = get_task("NoSuchTask-v1")
    assert unknown.expert is None and unknown.groups == FALLBACK_GROUPS and unknown.splits == ()


def test_a_toy_task_collects_converts_trains_and_evaluates(tmp_path):
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.evaluate.evaluate import EvalConfig, evaluate
    from bagbc.sim.observe import ObsConfig
    from bagbc.commands import train
    from bagbc.train.config import ModelOverrides, train_config

    raw = collect(CollectConfig(env=TOY, episodes=2, out=tmp_path / "raw", max_episode_steps=10))
    ds = convert(ConvertConfig(raw=raw, out=tmp_path / "ds", obs=ObsConfig(points=64, camera=(32, 32))))
    manifest = json.loads((ds / "manifest.json").read_text())
    assert manifest["group_names"] == ["cube", "robot"] and manifest["objects"] == ["toy-cube"]
    run = train(train_config(data=[ds], out=tmp_path / "run", steps=5, batch_size=4, log_every=5, checkpoint_every=5,
                            model=ModelOverrides(pn_hidden=16, embed_dim=16, heads=1, head_dim=8, mlp_dim=16, blocks=1,
                                                 head_hidden=16)))
    res = evaluate(EvalConfig(model=run, episodes=1, max_steps=3))
    split = res["summary"]["splits"]["all"]
    assert split["episodes"] == 1 and list(split["objects"]) == ["toy-cube"]


def test_evaluations_default_never_runs_past_the_tasks_own_limit():
    from bagbc.policy import default_max_steps

    longest = lambda task, steps: {"demo_length": {task: {"max": steps}}}  # noqa: E731
    # the chairs' longest demonstration, 193 steps: 1.2 x would be 240, the challenge allows 200
    assert get_task("BagbcPushChair-v1").step_limit == 200
    assert default_max_steps(longest("BagbcPushChair-v1", 193), "BagbcPushChair-v1") == 200
    assert default_max_steps(longest("BagbcPushChair-v1", 120), "BagbcPushChair-v1") == 150
    assert default_max_steps(longest("BagbcMoveBucket-v1", 199), "BagbcMoveBucket-v1") == 200
    assert default_max_steps(longest("BagbcOpenDrawer-v1", 250), "BagbcOpenDrawer-v1") == 300
    # a task without a declared limit follows its demonstrations alone (PushCube-v1 registers 50)
    assert get_task("PushCube-v1").step_limit is None
    assert default_max_steps(longest("PushCube-v1", 99), "PushCube-v1") == 120
    assert default_max_steps({}, "PushCube-v1") == 100
