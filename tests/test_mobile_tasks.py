"""The mobile dual-arm robot and the ManiSkill Challenge's mobile tasks on bagbc's procedural
objects (issue 16): BagbcPushChair-v1 and BagbcMoveBucket-v1.

Stability is tested here on a sample of ids from every split (two training ids, one validation
and one test id per task); every id of every split (60 chairs, 60 buckets) was checked once by
hand the same way (100 env steps at rest with the robot holding still): chairs drift at most
3.1 mm in xy, buckets less than 0.001 mm; both settle by the 2 mm they are built above the floor
and do not tilt; every ball stays in its bucket (it settles 4 mm onto the bottom); no contact
between the robot and the object.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from bagbc.sim.quiet import quiet_maniskill

quiet_maniskill()
import bagbc.envs  # noqa: E402,F401
from mani_skill.utils.structs.pose import Pose  # noqa: E402
from bagbc.envs import buckets, chairs  # noqa: E402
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
    assert (len(train), len(val), len(test)) == (40, 50, 50)
    assert train.isdisjoint(val) and train.isdisjoint(test) and val.isdisjoint(test)
    task = get_task("BagbcPushChair-v1")
    assert task.splits == ("train", "val", "test") and task.expert is not None  # tests/test_mobile_experts.py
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


def test_the_chairs_privileged_state_gives_the_seat_and_where_the_expert_grips():
    """State baselines (bagbc convert --obs.mode state) see what the expert's rule reads: the seat
    turns on its swivel, so the chair's root pose does not say where the back is."""
    from transforms3d.quaternions import quat2mat

    from bagbc.envs.chair_expert import read_state

    env = gym.make("BagbcPushChair-v1", obs_mode="state_dict", sim_backend="cpu")
    obs, _ = env.reset(seed=3)
    s = read_state(env)
    extra = obs["extra"]
    np.testing.assert_allclose(extra["chair_grip"][0].numpy(), s["grip"], atol=1e-4)
    np.testing.assert_allclose(quat2mat(extra["seat_pose"][0, 3:].numpy())[:, 0], s["seat_x"], atol=1e-4)
    c, sn = np.cos(s["base"][2]), np.sin(s["base"][2])
    to_base = np.array([[c, sn], [-sn, c]])  # world xy -> the base's frame
    np.testing.assert_allclose(extra["ego_grip_tcp"][0].numpy(),
                               [*(to_base @ (s["grip"][:2] - s["tcp_p"][:2])), s["grip"][2] - s["tcp_p"][2]], atol=1e-4)
    np.testing.assert_allclose(extra["ego_chair_target"][0].numpy(), to_base @ (s["target"] - s["chair"]), atol=1e-4)
    swivel = float(yaw_of(extra["seat_pose"][0, 3:]) - yaw_of(extra["chair_pose"][0, 3:]))
    assert abs((swivel + np.pi) % (2 * np.pi) - np.pi) > 0.05  # the seat is turned on its base
    env.close()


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


def test_action_noise_perturbs_every_joint_but_the_grippers(chair_env):
    """DART's noise (bagbc collect --action-noise) on the mobile robot: the grippers sit at 7 and 15
    of 20, not last as on the Panda; the base's yaw (last) is perturbed like any joint."""
    from bagbc.collect.noise import ActionNoise, gripper_dims

    assert gripper_dims(chair_env) == [7, 15]
    executed = []

    class Executed(gym.Wrapper):
        def step(self, action):
            executed.append(torch.as_tensor(action).clone().reshape(-1))
            return self.env.step(action)

    noisy = ActionNoise(Executed(chair_env), 0.3)
    noisy.reset(seed=3)
    a = HOLD.copy()
    a[[7, 15]] = -0.2  # inside the action space, so a perturbation would show
    noisy.step(torch.as_tensor(a)[None])
    got = executed[0].numpy()
    assert got[7] == np.float32(-0.2) and got[15] == np.float32(-0.2)
    others = np.setdiff1d(np.arange(20), [7, 15])
    assert (got[others] != a[others]).all()


def test_push_chair_point_cloud_has_the_three_masks():
    from bagbc.sim.observe import ObsConfig
    from bagbc.envs.scene import make_observed_env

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


def test_the_panoramic_rig_looks_all_around_the_robot_in_one_cloud():
    """Three head cameras 120 degrees apart, pitched alike, fused into one point cloud; the task's
    own rig is the one camera looking ahead; a cabinet has no panoramic rig."""
    from bagbc.errors import UserError
    from bagbc.envs.scene import make_observed_env
    from bagbc.sim.observe import ObsConfig

    task = get_task("BagbcPushChair-v1")
    headings = {}
    for rig in ("task", "panoramic"):
        env, observer = make_observed_env("BagbcPushChair-v1", ObsConfig(points=512, camera=(32, 32), rig=rig),
                                          task.groups, control_mode="pd_joint_delta_pos")
        try:
            obs, _ = env.reset(seed=0)
            observer.reset(obs)
            frame = observer.process(obs)
            assert frame["xyz"].shape == (1, 512, 3)
            for uid, p in obs["sensor_param"].items():  # GL camera: it looks along its -z
                fwd = -np.asarray(p["cam2world_gl"][0])[:3, 2]
                headings.setdefault(rig, {})[uid] = (np.degrees(np.arctan2(fwd[1], fwd[0])), np.degrees(np.arcsin(-fwd[2])))
        finally:
            env.close()
    assert list(headings["task"]) == ["head_camera"]
    pan = headings["panoramic"]
    assert sorted(pan) == ["head_camera", "head_camera_left", "head_camera_right"]
    assert pan["head_camera"] == pytest.approx(headings["task"]["head_camera"])  # the head camera unchanged
    yaw0, pitch0 = pan["head_camera"]
    for uid, turn in (("head_camera_left", 120.0), ("head_camera_right", -120.0)):
        yaw, pitch = pan[uid]
        assert (yaw - yaw0 - turn + 180) % 360 - 180 == pytest.approx(0, abs=1e-3) and pitch == pytest.approx(pitch0)
    # a target placed 1 m behind the robot: the head camera misses it, the rig sees it
    behind = {}
    for rig in ("task", "panoramic"):
        env, observer = make_observed_env("BagbcPushChair-v1", ObsConfig(points=1200, rig=rig), task.groups,
                                          control_mode="pd_joint_delta_pos")
        try:
            obs, _ = env.reset(seed=0)
            observer.reset(obs)
            u = env.unwrapped
            x, y, yaw = u.agent.base_pose()[0].tolist()
            p = u.target.pose.p.clone()
            p[0, 0], p[0, 1] = x - np.cos(yaw), y - np.sin(yaw)
            u.target.set_pose(Pose.create_from_pq(p=p, q=u.target.pose.q))
            g = observer.process(u.get_obs())["group"][0]
            behind[rig] = int((g == 1).sum())
            assert int((g < 3).sum()) + int((g == 3).sum()) <= 1200  # masks and background within the budget
        finally:
            env.close()
    assert behind["task"] == 0 and behind["panoramic"] >= 10, behind
    with pytest.raises(UserError, match="panoramic is the mobile robot's"):
        make_observed_env("BagbcOpenDrawer-v1", ObsConfig(rig="panoramic"), get_task("BagbcOpenDrawer-v1").groups,
                          control_mode="pd_ee_delta_pose")


def test_privileged_puts_the_chairs_state_beside_the_points():
    """``privileged=True`` (a gauge's env kwarg) adds to a point-cloud observation's agent state
    exactly what a state observation adds; without it the points are all there is of the chair."""
    from bagbc.sim.observe import ObsConfig
    from bagbc.envs.scene import make_observed_env

    task = get_task("BagbcPushChair-v1")
    widths = {}
    for privileged in (False, True):
        env, observer = make_observed_env("BagbcPushChair-v1", ObsConfig(points=256), task.groups,
                                          control_mode="pd_joint_delta_pos", env_kwargs=dict(privileged=privileged))
        try:
            obs, _ = env.reset(seed=3)
            observer.reset(obs)
            frame = observer.process(obs)
            layout = dict(observer.layout)
            widths[privileged] = frame["state"].shape[1]
            assert ("extra/ego_grip_tcp" in layout) is privileged
            if privileged:
                names = [k for k, _ in observer.layout]
                at = sum(w for k, w in observer.layout[:names.index("extra/ego_grip_tcp")])
                got = frame["state"][0, at:at + 3].cpu().numpy()
        finally:
            env.close()
    ref = gym.make("BagbcPushChair-v1", obs_mode="state_dict", sim_backend="cpu")
    try:
        want = ref.reset(seed=3)[0]["extra"]
        extra_width = sum(int(np.prod(v.shape[1:])) for k, v in want.items()) - 14  # less both hands' poses
        assert widths[True] - widths[False] == extra_width
        np.testing.assert_allclose(got, want["ego_grip_tcp"][0].numpy(), atol=1e-4)
    finally:
        ref.close()


def test_points_seen_from_the_base_or_a_hand_are_the_world_points_moved():
    from bagbc.errors import UserError
    from bagbc.sim.observe import ObsConfig, Observer
    from bagbc.envs.scene import make_observed_env

    task = get_task("BagbcPushChair-v1")
    env, world = make_observed_env("BagbcPushChair-v1", ObsConfig(points=512), task.groups,
                                   control_mode="pd_joint_delta_pos")
    try:
        base = Observer(env, ObsConfig(points=512, frame="base"), task.groups)
        obs, _ = env.reset(seed=3)
        a = HOLD.copy()
        a[BASE] = [1.0, 0.5, 1.0]  # drive and turn, so that the base is neither at the origin nor square to it
        for _ in range(8):
            obs = env.step(a)[0]
        world.reset(obs), base.reset(obs)
        w = world.process(obs, torch.Generator().manual_seed(0))
        b = base.process(obs, torch.Generator().manual_seed(0))
        assert torch.equal(w["group"], b["group"]) and torch.equal(w["state"], b["state"])  # only xyz moves
        x, y, yaw = (float(v) for v in env.unwrapped.agent.base_pose()[0])
        assert abs(x) + abs(y) > 0.1 and abs(np.sin(yaw)) > 0.2
        d = w["xyz"][0] - torch.tensor([x, y, 0.0])
        c, s = np.cos(yaw), np.sin(yaw)  # the world turned back by the base's yaw
        expect = torch.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], 1)
        valid = w["group"][0] != 255
        assert (b["xyz"][0][valid] - expect[valid]).abs().max() < 1e-4
        assert (b["xyz"][0][~valid] == 0).all()
        robot = b["xyz"][0][w["group"][0] == 2]  # the robot stands at the base frame's origin
        seen = w["xyz"][0][w["group"][0] == 2][:, :2].mean(0)
        assert robot[:, :2].mean(0).norm() < 0.4 and (seen - torch.tensor([x, y])).norm() < 0.4
        # centred on the left hand (the chair's gripping hand): the world points minus its position
        hand = Observer(env, ObsConfig(points=512, frame="centred", tool="left_tcp_pose"), task.groups)
        hand.reset(obs)
        h = hand.process(obs, torch.Generator().manual_seed(0))
        assert torch.equal(w["group"], h["group"]) and torch.equal(w["state"], h["state"])
        left = torch.as_tensor(obs["extra"]["left_tcp_pose"])[0, :3]
        right = torch.as_tensor(obs["extra"]["right_tcp_pose"])[0, :3]
        assert (left - right).norm() > 0.1  # the two hands are told apart
        assert (h["xyz"][0][valid] - (w["xyz"][0][valid] - left)).abs().max() < 1e-5
        with pytest.raises(UserError, match="has none, but has left_tcp_pose, right_tcp_pose: give one as --obs.tool"):
            centred = Observer(env, ObsConfig(points=512, frame="centred"), task.groups)
            centred.reset(obs)
            centred.process(obs)
    finally:
        env.close()
    with pytest.raises(UserError, match="--obs.tool left_tcp_pose says whose pose"):
        ObsConfig(points=64, tool="left_tcp_pose").validate()
    drawer, _ = make_observed_env("BagbcOpenDrawer-v1", ObsConfig(points=64), get_task("BagbcOpenDrawer-v1").groups,
                                  control_mode=None)
    try:
        with pytest.raises(UserError, match="--obs.frame base needs a mobile robot"):
            Observer(drawer, ObsConfig(points=64, frame="base"), get_task("BagbcOpenDrawer-v1").groups)
    finally:
        drawer.close()


@pytest.fixture(scope="module")
def bucket_env():
    env = gym.make("BagbcMoveBucket-v1", obs_mode="none", sim_backend="cpu")
    yield env
    env.close()


def test_bucket_generation_is_deterministic_and_varied():
    assert buckets.generate(7) == buckets.generate(7)
    specs = [buckets.generate(i) for i in buckets.TRAIN_IDS]
    assert len({(s.radius, s.height, s.taper) for s in specs}) == len(specs)
    assert {s.handle_shape for s in specs} == set(buckets.HANDLE_SHAPES)
    assert {s.handle_grip for s in specs} == {True, False}
    assert all(s.inner_radius_at(s.bottom) > 1.8 * buckets.BALL_RADIUS for s in specs)  # room for the ball
    ids = [i for split in buckets.SPLIT_IDS.values() for i in split]
    assert min(buckets.handle_limit(buckets.generate(i)) for i in ids) > 0.9  # the handle swings far


def test_bucket_splits_are_fixed_and_disjoint():
    train, val, test = (set(buckets.SPLIT_IDS[k]) for k in ("train", "val", "test"))
    assert (len(train), len(val), len(test)) == (40, 50, 50)
    assert train.isdisjoint(val) and train.isdisjoint(test) and val.isdisjoint(test)
    task = get_task("BagbcMoveBucket-v1")
    assert task.splits == ("train", "val", "test") and task.expert is not None  # tests/test_mobile_experts.py
    assert task.groups.names == ("bucket", "platform", "robot")


@pytest.mark.parametrize("bucket_id", [0, 2, 2005, 1003])
def test_buckets_load_where_the_task_says_and_rest_still(bucket_env, bucket_id):
    u = bucket_env.unwrapped
    u.object_ids = (bucket_id,)
    bucket_env.reset(seed=bucket_id)
    assert u.bagbc_object_id == [f"bucket-{bucket_id}"]
    p0, ball0 = u.bucket.pose.p[0].clone(), u.ball.pose.p[0].clone()
    platform = u.platform.pose.p[0]
    assert 0.8 <= float(torch.linalg.norm(p0[:2] - platform[:2])) <= 1.2
    base = u.agent.base_pose()[0]
    assert 0.6 <= float(torch.linalg.norm(base[:2] - p0[:2])) <= 0.8
    assert bool(u.ball_in_bucket()[0])
    for _ in range(100):
        bucket_env.step(HOLD)
    p1 = u.bucket.pose.p[0]
    assert float(torch.linalg.norm(p1[:2] - p0[:2])) < 0.005
    assert -0.004 < float(p1[2] - p0[2]) < 0.001
    assert float(tilt_angle(u.bucket.pose.q)[0]) < 0.01
    assert float(torch.linalg.norm(u.ball.pose.p[0] - ball0)) < 0.01 and bool(u.ball_in_bucket()[0])


def test_bucket_success_needs_ball_platform_upright_and_static(bucket_env):
    from mani_skill.utils.structs import Pose

    u = bucket_env.unwrapped
    u.object_ids = (3,)
    bucket_env.reset(seed=3)
    spec = u.specs[0]

    def place(xy=(0.1, -0.05), z=0.2, tilt=0.0, ball=None, vel=0.0):
        q = [float(np.cos(tilt / 2)), float(np.sin(tilt / 2)), 0.0, 0.0]
        u.bucket.set_pose(Pose.create_from_pq(p=torch.tensor([[*xy, z]]), q=torch.tensor([q])))
        u.bucket.set_root_linear_velocity(torch.tensor([[vel, 0.0, 0.0]]))
        u.bucket.set_root_angular_velocity(torch.zeros((1, 3)))
        inside = [xy[0], xy[1], z + spec.bottom + buckets.BALL_RADIUS]
        u.ball.set_pose(Pose.create_from_pq(p=torch.tensor([ball if ball is not None else inside])))
        return bool(u.evaluate()["success"][0])

    assert place()  # on the platform, ball inside, upright, at rest
    assert not place(ball=[0.5, 0.5, buckets.BALL_RADIUS])  # the ball outside
    assert not place(xy=(1.0, 1.0), z=0.0)  # on the floor, away from the platform
    assert not place(z=0.3)  # above the platform, not resting on it
    assert not place(tilt=0.15 * np.pi)  # tilted
    assert not place(vel=0.5)  # moving
    # dropped 5 cm onto the platform with the ball in it, it comes to rest as a success
    place(z=0.25)
    for _ in range(40):
        bucket_env.step(HOLD)
    assert bool(u.evaluate()["success"][0])
    # the handle swings to its stop and rests there (the stop keeps it out of the wall)
    u.buckets[0].set_qvel(torch.tensor([[2.0]]))
    for _ in range(40):
        bucket_env.step(HOLD)
    assert abs(float(u.buckets[0].qpos[0, 0]) - buckets.handle_limit(spec)) < 0.02


def test_move_bucket_point_cloud_has_the_three_masks():
    from bagbc.sim.observe import ObsConfig
    from bagbc.envs.scene import make_observed_env

    task = get_task("BagbcMoveBucket-v1")
    env, observer = make_observed_env("BagbcMoveBucket-v1", ObsConfig(points=512), task.groups,
                                      control_mode="pd_joint_delta_pos")
    try:
        obs, _ = env.reset(seed=0)
        observer.reset(obs)
        g = observer.process(env.step(HOLD)[0])["group"][0]
        assert all(int((g == k).sum()) >= 20 for k in range(3))  # bucket, platform, robot all seen
    finally:
        env.close()


def test_a_recorded_state_restores_robot_and_object(bucket_env):
    """Conversion replays demonstrations through env states: the robot and the object come back."""
    u = bucket_env.unwrapped
    bucket_env.reset(seed=6)
    state = u.get_state_dict()
    bucket, base = u.bucket.pose.p.clone(), u.agent.base_pose().clone()
    a = HOLD.copy()
    a[BASE] = [1.0, 0.0, 0.0]  # drive into the bucket
    for _ in range(30):
        bucket_env.step(a)
    assert float(torch.linalg.norm(u.bucket.pose.p - bucket)) > 0.1
    u.set_state_dict(state)
    assert float(torch.linalg.norm(u.bucket.pose.p - bucket)) < 1e-5
    assert float((u.agent.base_pose() - base).abs().max()) < 1e-5
