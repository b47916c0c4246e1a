"""``BagbcPushChair-v1``: push a procedural swivel chair onto a target marker on the floor, with
the mobile dual-Panda robot (the ManiSkill Challenge's PushChair, on bagbc's own chairs).

Each episode draws a chair id from the split (``split="train" | "val" | "test"``, see
:mod:`bagbc.envs.chairs`) and, from the episode seed: the chair 0.8-1.2 m from the target (the
world origin) in any direction, its seat facing the target within +-0.4 pi, its star base and
casters at random angles; the robot 0.8-1.2 m behind the chair (on the far side from the target,
within +-0.1 pi of the line through both), facing the chair within +-0.05 pi, arms tucked (the robot's rest pose).
Success: the chair's base within 0.15 m of the target (xy), tilted less than 0.05 pi, and static
(linear speed < 0.1 m/s, angular < 0.2 rad/s). 200 steps. Masks: chair, target, robot.
The observation holds the agent state and both hands' poses; where the chair and the target are
must be read from the point cloud (state observations add them, for state baselines only).

Measured on this 2-core machine, niced (``nice -n 19``) while a training study ran on both cores
(load average ~4), ``pd_joint_delta_pos``, point clouds through
``bagbc.sim.scene.make_observed_env`` (one 128x128 head camera, 1200 points, the observer's
downsampling included): 75 env steps/s with bagbc's fast rendering (the default), 12.6 with the
stock meshes (``--obs.render full``). At seed 0 the 1200 points hold 231 chair, 29 target and 940
robot points (nothing else is left once the floor is dropped). The chairs (60 ids, 8.2-14.2 kg)
rest still: after 100 steps at most 3.1 mm of drift, no tilt (see tests/test_mobile_tasks.py).
Pushed by the robot's base at 0.4 m/s for 5 s, a chair rolls 1.2-1.7 m and stays upright; an
aligned chair coasting from 0.5 m/s slows to 0.19-0.37 m/s in 1 s (rolling resistance).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.building.ground import build_ground
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Articulation, Pose

from bagbc.envs.chairs import SPLIT_IDS, Box, ChairSpec, base_boxes, generate, seat_boxes
from bagbc.envs.mobile_robot import UID as ROBOT_UID
from bagbc.envs.mobile_robot import DualPandaMobile
from bagbc.registry import register_task
from bagbc.sim.groups import ROBOT, GroupSpec

GOAL_RADIUS = 0.15
MAX_TILT = 0.05 * np.pi
MAX_LIN_SPEED, MAX_ANG_SPEED = 0.1, 0.2
CHAIR_DISTANCE = (0.8, 1.2)
ROBOT_DISTANCE = (0.8, 1.2)
FACING_RANGE = 0.4 * np.pi
ROBOT_ANGLE_RANGE, ROBOT_YAW_RANGE = 0.1 * np.pi, 0.05 * np.pi
#: Rubber-like casters on the floor.
WHEEL_FRICTION = 0.6
#: The quaternion turning a joint frame's x-axis (ManiSkill's joint axis) onto +z.
_QZ = [float(np.sqrt(0.5)), 0.0, -float(np.sqrt(0.5)), 0.0]


def _quat(yaw: float = 0.0, pitch: float = 0.0) -> list[float]:
    """wxyz of Rz(yaw) * Ry(pitch)."""
    cz, sz, cy, sy = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    return [float(cz * cy), float(-sz * sy), float(cz * sy), float(sz * cy)]


def _yaw_q(yaw) -> torch.Tensor:
    yaw = torch.as_tensor(yaw, dtype=torch.float32)
    z = torch.zeros_like(yaw)
    return torch.stack([torch.cos(yaw / 2), z, z, torch.sin(yaw / 2)], -1)


def add_boxes(link, boxes: list[Box], mass: float, color, material=None) -> None:
    """Box collisions and visuals of one link, the link's ``mass`` spread by volume."""
    density = mass / sum(b.volume for b in boxes)
    render = sapien.render.RenderMaterial(base_color=[*color, 1.0])
    for b in boxes:
        pose = sapien.Pose(p=[float(c) for c in b.center], q=_quat(b.yaw, b.pitch))
        half = [float(h) for h in b.half]
        link.add_box_collision(pose=pose, half_size=half, density=density, material=material)
        link.add_box_visual(pose=pose, half_size=half, material=render)


def build_chair(scene, spec: ChairSpec, name: str, scene_idx: int):
    """Builds the chair articulation in one sub-scene; returns it with its root (base) at the origin."""
    b = scene.create_articulation_builder()
    b.disable_self_collisions = True  # wheels turn inside their forks, the seat sleeve over the post
    b.set_scene_idxs([scene_idx])
    b.initial_pose = sapien.Pose(p=[0.0, 0.0, 0.002])
    base = b.create_link_builder()
    base.set_name("base")
    add_boxes(base, base_boxes(spec), spec.base_mass, spec.frame_color)
    seat = b.create_link_builder(base)
    seat.set_name("seat")
    seat.set_joint_name("swivel")
    seat.set_joint_properties("continuous", limits=[[-np.inf, np.inf]],
                              pose_in_parent=sapien.Pose(p=[0, 0, spec.swivel_z], q=_QZ),
                              pose_in_child=sapien.Pose(q=_QZ), damping=spec.swivel_damping)
    add_boxes(seat, seat_boxes(spec), spec.seat_mass, spec.seat_color)
    c = spec.caster
    rubber = sapien.physx.PhysxMaterial(static_friction=WHEEL_FRICTION, dynamic_friction=WHEEL_FRICTION,
                                        restitution=0.0)
    wheel_render = sapien.render.RenderMaterial(base_color=[*spec.wheel_color, 1.0])
    axle_q = _quat(yaw=np.pi / 2)  # the joint's x-axis onto the fork's y
    for i, a in enumerate(spec.leg_angles()):
        fork = b.create_link_builder(base)
        fork.set_name(f"caster{i}")
        fork.set_joint_name(f"casterjoint{i}")
        pivot = [float(spec.leg_reach * np.cos(a)), float(spec.leg_reach * np.sin(a)), float(c.pivot_z)]
        yaw = sapien.Pose(q=_quat(yaw=float(a)))
        fork.set_joint_properties("continuous", limits=[[-np.inf, np.inf]],
                                  pose_in_parent=sapien.Pose(p=pivot) * yaw * sapien.Pose(q=_QZ),
                                  pose_in_child=sapien.Pose(q=_QZ), damping=c.swivel_damping)
        fork_half = [c.trail / 2 + 0.008, c.wheel_half_width + 0.006, c.drop / 2]
        fork_pose = sapien.Pose(p=[-c.trail / 2, 0.0, -c.drop / 2])
        fork.add_box_collision(pose=fork_pose, half_size=fork_half, density=c.fork_mass / (8 * np.prod(fork_half)))
        fork.add_box_visual(pose=fork_pose, half_size=fork_half,
                            material=sapien.render.RenderMaterial(base_color=[*spec.frame_color, 1.0]))
        wheel = b.create_link_builder(fork)
        wheel.set_name(f"wheel{i}")
        wheel.set_joint_name(f"wheeljoint{i}")
        wheel.set_joint_properties("continuous", limits=[[-np.inf, np.inf]],
                                   pose_in_parent=sapien.Pose(p=[-c.trail, 0.0, -c.drop], q=axle_q),
                                   pose_in_child=sapien.Pose(q=axle_q), damping=c.axle_damping)
        volume = np.pi * c.wheel_radius ** 2 * (2 * c.wheel_half_width + 4 / 3 * c.wheel_radius)
        wheel.add_capsule_collision(pose=sapien.Pose(q=axle_q), radius=c.wheel_radius, half_length=c.wheel_half_width,
                                    density=c.wheel_mass / volume, material=rubber)
        wheel.add_capsule_visual(pose=sapien.Pose(q=axle_q), radius=c.wheel_radius, half_length=c.wheel_half_width,
                                 material=wheel_render)
    art = b.build(name=name, fix_root_link=False)
    joints = {j.name.split("_")[-1]: j for j in art.active_joints}
    joints["swivel"].set_friction(spec.swivel_friction)
    for i in range(spec.legs):
        joints[f"casterjoint{i}"].set_friction(c.swivel_friction)
        joints[f"wheeljoint{i}"].set_friction(c.axle_friction)
    return art


def build_target(scene, name: str = "target", radius: float = GOAL_RADIUS):
    """A flat disc on the floor (visual only: nothing collides with it), kinematic."""
    b = scene.create_actor_builder()
    b.add_cylinder_visual(radius=radius, half_length=0.001, pose=sapien.Pose(p=[0, 0, 0.003], q=_QZ),
                          material=sapien.render.RenderMaterial(base_color=[0.9, 0.15, 0.1, 1.0]))
    b.initial_pose = sapien.Pose()
    return b.build_kinematic(name=name)


def tilt_angle(q: torch.Tensor) -> torch.Tensor:
    """(B,) the angle between the body's +z and the world's +z, from wxyz quaternions (B, 4)."""
    w, x, y, z = q.unbind(-1)
    up_z = 1 - 2 * (x * x + y * y)
    return torch.arccos(up_z.clamp(-1, 1))


def yaw_of(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def robot_behind(u: np.ndarray, anchor_xy: np.ndarray, away_angle: np.ndarray, distance=ROBOT_DISTANCE):
    """(xy (B, 2), yaw (B,)) from uniforms ``u`` (B, 3) in [0, 1): the robot 0.8-1.2 m from
    ``anchor_xy`` in the direction ``away_angle`` (within +-0.1 pi), facing the anchor within +-0.05 pi."""
    ang = away_angle + (2 * u[:, 0] - 1) * ROBOT_ANGLE_RANGE
    d = distance[0] + u[:, 1] * (distance[1] - distance[0])
    xy = anchor_xy + d[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    yaw = ang + np.pi + (2 * u[:, 2] - 1) * ROBOT_YAW_RANGE
    return xy, np.mod(yaw + np.pi, 2 * np.pi) - np.pi  # in [-pi, pi): PhysX keeps a joint within +-2 pi


class MobileDualArmEnv(BaseEnv):
    """What the chair and bucket tasks share: the robot, the floor, the cameras, objects by id."""

    SUPPORTED_ROBOTS = [ROBOT_UID]
    SUPPORTED_REWARD_MODES = ["dense", "normalized_dense", "sparse", "none"]
    agent: DualPandaMobile
    split_ids: dict[str, tuple[int, ...]] = {}

    def __init__(self, *args, robot_uids=ROBOT_UID, split: str = "train", object_ids=None,
                 reconfiguration_freq=None, num_envs=1, **kwargs):
        if split not in self.split_ids:
            raise ValueError(f"split must be one of {list(self.split_ids)}, not {split!r}")
        self.split = split
        self.object_ids = tuple(object_ids) if object_ids is not None else self.split_ids[split]
        if reconfiguration_freq is None:  # a new object every episode (one env); fixed per env when batched
            reconfiguration_freq = 1 if num_envs == 1 else 0
        super().__init__(*args, robot_uids=robot_uids, reconfiguration_freq=reconfiguration_freq,
                         num_envs=num_envs, **kwargs)

    @property
    def _default_sensor_configs(self):
        return []  # the robot's own head camera

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[2.2, -2.2, 2.4], target=[0.0, 0.0, 0.3])
        return CameraConfig("render_camera", pose, 512, 512, 1.2, 0.01, 100)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose())

    def _load_scene(self, options: dict):
        self.ground = build_ground(self.scene)
        self._load_objects(options)

    def _load_objects(self, options: dict):
        raise NotImplementedError

    def _episode_uniform(self, env_idx: torch.Tensor, low, high, size: int = 1) -> np.ndarray:
        """(len(env_idx), size) uniforms from each env's episode stream."""
        draws = np.asarray(self._batched_episode_rng.uniform(low, high, size=(size,))).reshape(self.num_envs, size)
        return draws[env_idx.cpu().numpy()]

    def _place_robot(self, env_idx: torch.Tensor, xy: np.ndarray, yaw: np.ndarray, torso: float = 0.0) -> None:
        qpos = torch.stack([self.agent.rest_qpos(base_xy=(float(x), float(y)), base_yaw=float(a), torso=torso)
                            for (x, y), a in zip(xy, yaw)]).to(self.device)
        self.agent.reset(qpos)
        self.agent.robot.set_qpos(qpos)

    def _get_obs_extra(self, info: dict):
        return dict(left_tcp_pose=self.agent.tcps["left"].pose.raw_pose,
                    right_tcp_pose=self.agent.tcps["right"].pose.raw_pose)


def chair_object(env) -> str:
    """The episode's chair, e.g. 'chair-3' (the first sub-scene's, with several)."""
    return env.unwrapped.bagbc_object_id[0]


#: The challenge's three masks: the chair (all its links), the target marker, the robot.
CHAIR_GROUPS = GroupSpec(("chair", "target", "robot"), (("@attr:chair_links",), ("target",), ROBOT))


@register_task("BagbcPushChair-v1", expert=None, groups=CHAIR_GROUPS, splits=tuple(SPLIT_IDS),
               object_name=chair_object)
@register_env("BagbcPushChair-v1", max_episode_steps=200)
class PushChairEnv(MobileDualArmEnv):
    """Push the swivel chair onto the target marker (see the module doc)."""

    split_ids = SPLIT_IDS

    def _load_objects(self, options: dict):
        ids = self._batched_episode_rng.choice(np.array(self.object_ids))
        self.specs: list[ChairSpec] = [generate(int(i)) for i in ids]
        chairs = [build_chair(self.scene, spec, f"chair{i}", i) for i, spec in enumerate(self.specs)]
        self.chairs = chairs
        self.chair = Articulation.merge(chairs, name="chair")
        self.add_to_state_dict_registry(self.chair)
        #: every link of the episode's chair, in every sub-scene (the chair mask)
        self.chair_links = [link for art in chairs for link in art.links]
        self.target = build_target(self.scene)
        self.bagbc_object_id = [f"chair-{s.chair_id}" for s in self.specs]

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            self.target.set_pose(Pose.create_from_pq(p=torch.zeros((b, 3))))
            u = self._episode_uniform(env_idx, 0.0, 1.0, size=7)
            phi = u[:, 0] * 2 * np.pi  # the chair's direction from the target
            d = CHAIR_DISTANCE[0] + u[:, 1] * (CHAIR_DISTANCE[1] - CHAIR_DISTANCE[0])
            chair_xy = d[:, None] * np.stack([np.cos(phi), np.sin(phi)], 1)
            seat_yaw = phi + np.pi + (2 * u[:, 2] - 1) * FACING_RANGE
            base_yaw = u[:, 3] * 2 * np.pi
            p = torch.zeros((b, 3))
            p[:, :2] = torch.as_tensor(chair_xy, dtype=torch.float32)
            p[:, 2] = 0.002
            self.chair.set_pose(Pose.create_from_pq(p=p, q=_yaw_q(base_yaw)))
            self.chair.set_root_linear_velocity(torch.zeros((b, 3)))
            self.chair.set_root_angular_velocity(torch.zeros((b, 3)))
            for row, i in enumerate(env_idx.tolist()):  # chairs differ in their joints: one by one
                art = self.chairs[i]
                names = [j.name.split("_")[-1] for j in art.active_joints]
                angles = self._episode_uniform(torch.tensor([i]), -np.pi, np.pi, size=len(names))[0]
                qpos = torch.zeros((1, len(names)))
                for k, n in enumerate(names):
                    qpos[0, k] = float(seat_yaw[row] - base_yaw[row]) if n == "swivel" else float(angles[k])
                art.set_qpos(qpos)
                art.set_qvel(qpos * 0)
            xy, yaw = robot_behind(u[:, 4:7], chair_xy, phi)
            self._place_robot(env_idx, xy, yaw)

    # -- task logic -------------------------------------------------------------------------------
    def chair_position(self) -> torch.Tensor:
        return self.chair.pose.p

    def evaluate(self):
        pose = self.chair.pose
        dist = torch.linalg.norm(pose.p[:, :2] - self.target.pose.p[:, :2], axis=1)
        tilt = tilt_angle(pose.q)
        lin = torch.linalg.norm(self.chair.root_linear_velocity, axis=1)
        ang = torch.linalg.norm(self.chair.root_angular_velocity, axis=1)
        at_target, upright = dist < GOAL_RADIUS, tilt < MAX_TILT
        static = (lin < MAX_LIN_SPEED) & (ang < MAX_ANG_SPEED)
        return {"success": at_target & upright & static, "at_target": at_target, "upright": upright,
                "static": static, "chair_distance": dist, "chair_tilt": tilt}

    def _get_obs_extra(self, info: dict):
        obs = super()._get_obs_extra(info)
        if "state" in self.obs_mode:  # privileged state, for state-based baselines only
            obs.update(chair_pose=self.chair.pose.raw_pose, target_pos=self.target.pose.p,
                       chair_vel=self.chair.root_linear_velocity)
        return obs

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        """For logging: approach the chair's back, then bring the chair to the target, upright."""
        chair_xy = self.chair.pose.p[:, :2]
        base_xy = self.agent.base_pose()[:, :2]
        reach = 1 - torch.tanh(2 * (torch.linalg.norm(base_xy - chair_xy, axis=1) - 0.6).clamp(min=0))
        push = 1 - torch.tanh(2 * info["chair_distance"])
        reward = reach + 3 * push - info["chair_tilt"]
        reward[info["success"]] = 5.0
        return reward

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info) / 5.0
