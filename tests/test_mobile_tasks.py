"""The mobile dual-arm robot and the ManiSkill Challenge's mobile tasks on bagbc's procedural
objects (issue 16): BagbcPushChair-v1.

Stability is tested here on a sample of ids from every split (the first two training ids, one
validation and one test id); every id of every split (60 chairs) was checked once by hand the same
way (100 env steps at rest with the robot holding still): chairs drift at most 3.1 mm in xy,
settle by the 2 mm they are built above the floor and do not tilt; no robot-chair contact.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from bagbc.sim.quiet import quiet_maniskill

quiet_maniskill()
import bagbc.envs  # noqa: E402,F401
from bagbc.envs import chairs  # noqa: E402
from bagbc.envs.mobile_robot import BASE_JOINTS, SIDES, robot_urdf  # noqa: E402
from bagbc.envs.mobile_scene import tilt_angle, yaw_of  # noqa: E402
from bagbc.envs.push_chair import FACING_RANGE  # noqa: E402
from bagbc.tasks import get_task  # noqa: E402

#: pd_joint_delta_pos: hold every joint, grippers open (the action layout of mobile_robot's doc).
HOLD = np.zeros(20, dtype=np.float32)
HOLD[[7, 15]] = 1.0
BASE = slice(17, 20)


@pytest.fixture(scope="module")
def chair_env():
    env = gym.make("BagbcPushChair-v1", obs_mode="none", sim_backend="cpu")
    yield env
    env.close()


def test_the_robot_is_two_prefixed_pandas_on_a_mobile_base():
    text = robot_urdf()
    assert text == robot_urdf()  # deterministic
    for side in SIDES:
        assert f'name="{side}_panda_joint7"' in text and f'name="{side}_panda_hand_tcp"' in text
    assert 'filename="franka_description' not in text  # meshes referenced where ManiSkill3 installed them
    assert 'name="panda_link0"' not in text


def test_chair_generation_is_deterministic_and_varied():
    assert chairs.generate(7) == chairs.generate(7)
    specs = [chairs.generate(i) for i in chairs.TRAIN_IDS]
    assert len({(s.seat_width, s.seat_height, s.leg_reach) for s in specs}) == len(specs)
    assert {s.legs for s in specs} == {4, 5, 6}
    assert {s.back_shape for s in specs} == set(chairs.BACK_SHAPES)
    assert {s.arms for s in specs} == {True, False}
    assert all(7.0 < s.mass < 16.0 for s in specs)
    assert chairs.generate(3) != chairs.generate(4)


def test_chair_splits_are_fixed_and_disjoint():
    train, val, test = (set(chairs.SPLIT_IDS[k]) for k in ("train", "val", "test"))
    assert (len(train), len(val), len(test)) == (40, 10, 10)
    assert train.isdisjoint(val) and train.isdisjoint(test) and val.isdisjoint(test)
    task = get_task("BagbcPushChair-v1")
    assert task.splits == ("train", "val", "test") and task.expert is None
    assert task.groups.names == ("chair", "target", "robot")


@pytest.mark.parametrize("chair_id", [0, 1, 2003, 1007])
def test_chairs_load_where_the_task_says_and_rest_still(chair_env, chair_id):
    u = chair_env.unwrapped
    u.object_ids = (chair_id,)
    chair_env.reset(seed=chair_id)
    assert u.bagbc_object_id == [f"chair-{chair_id}"]
    p0 = u.chair.pose.p[0].clone()
    # the episode's layout: chair 0.8-1.2 m from the target, facing it within 0.4 pi; robot behind
    assert 0.8 <= float(torch.linalg.norm(p0[:2])) <= 1.2
    seat = next(link for link in u.chair_links if link.name.endswith("seat"))
    to_target = torch.atan2(-p0[1], -p0[0])
    facing = torch.remainder(yaw_of(seat.pose.q)[0] - to_target + np.pi, 2 * np.pi) - np.pi
    assert abs(float(facing)) <= FACING_RANGE + 1e-4
    base = u.agent.base_pose()[0]
    assert 0.8 <= float(torch.linalg.norm(base[:2] - p0[:2])) <= 1.2
    assert float(torch.linalg.norm(base[:2])) > float(torch.linalg.norm(p0[:2]))  # the far side
    for _ in range(100):
        chair_env.step(HOLD)
    p1 = u.chair.pose.p[0]
    assert float(torch.linalg.norm(p1[:2] - p0[:2])) < 0.01
    assert -0.004 < float(p1[2] - p0[2]) < 0.001  # settles onto its wheels, does not sink
    assert float(tilt_angle(u.chair.pose.q)[0]) < 0.01
    assert torch.isfinite(u.chair.pose.raw_pose).all() and bool(u.evaluate()["static"][0])


def test_chair_success_needs_target_upright_and_static(chair_env):
    u = chair_env.unwrapped
    u.object_ids = (3,)
    chair_env.reset(seed=3)

    def place(xy=(0.05, -0.05), tilt=0.0, vel=0.0):
        q = [float(np.cos(tilt / 2)), float(np.sin(tilt / 2)), 0.0, 0.0]  # a roll about x
        from mani_skill.utils.structs import Pose

        u.chair.set_pose(Pose.create_from_pq(p=torch.tensor([[*xy, 0.0]]), q=torch.tensor([q])))
        u.chair.set_root_linear_velocity(torch.tensor([[vel, 0.0, 0.0]]))
        u.chair.set_root_angular_velocity(torch.zeros((1, 3)))
        return bool(u.evaluate()["success"][0])

    assert place()  # on the target, upright, at rest
    assert not place(xy=(0.3, 0.0))  # too far
    assert not place(tilt=0.1 * np.pi)  # tilted
    assert not place(vel=0.5)  # moving
    assert place(xy=(0.1, 0.0), tilt=0.03 * np.pi)  # within both tolerances


def test_the_base_joints_move_the_base(chair_env):
    u = chair_env.unwrapped
    chair_env.reset(seed=5)
    start = u.agent.base_pose()[0].clone()
    a = HOLD.copy()
    a[BASE] = [0.0, 0.0, 1.0]  # yaw at the full 1.57 rad/s
    for _ in range(10):
        chair_env.step(a)
    turned = u.agent.base_pose()[0]
    assert abs(float(turned[2] - start[2]) - 0.5 * 1.57) < 0.1
    a[BASE] = [-0.5, 0.0, 0.0]  # backwards (away from the chair) in the base's own frame, 0.5 m/s
    for _ in range(20):
        chair_env.step(a)
    moved = u.agent.base_pose()[0]
    step = moved[:2] - turned[:2]
    heading = torch.stack([torch.cos(turned[2]), torch.sin(turned[2])])
    assert float(step @ heading) < -0.4 and abs(float(step @ torch.stack([-heading[1], heading[0]]))) < 0.05
    # the per-joint mode: the base's world x, y, yaw as delta targets (stopped first: a mode
    # switch keeps the drives' velocity targets)
    chair_env.step(HOLD)
    u.agent.set_control_mode("pd_joint_delta_pos_all")
    u.agent.controller.reset()
    before = u.agent.base_pose()[0].clone()
    a = HOLD.copy()
    a[BASE] = [1.0, -1.0, 0.0]  # +0.05 m in x, -0.05 m in y per step
    for _ in range(10):
        chair_env.step(a)
    after = u.agent.base_pose()[0]
    assert 0.2 < float(after[0] - before[0]) < 0.55 and -0.55 < float(after[1] - before[1]) < -0.2  # PD lag
    u.agent.set_control_mode("pd_joint_delta_pos")
    u.agent.controller.reset()
    assert [j.name for j in u.agent.robot.active_joints[:3]] == list(BASE_JOINTS)


def test_push_chair_point_cloud_has_the_three_masks():
    from bagbc.sim.observe import ObsConfig
    from bagbc.sim.scene import make_observed_env

    task = get_task("BagbcPushChair-v1")
    env, observer = make_observed_env("BagbcPushChair-v1", ObsConfig(points=512), task.groups,
                                      control_mode="pd_joint_delta_pos")
    try:
        obs, _ = env.reset(seed=0)
        observer.reset(obs)
        frame = observer.process(env.step(HOLD)[0])
        g = frame["group"][0]
        assert all(int((g == k).sum()) >= 20 for k in range(3))  # chair, target, robot all seen
        assert frame["state"].shape[1] == 22 * 2 + 7 * 2  # qpos, qvel, both hands' poses
    finally:
        env.close()
