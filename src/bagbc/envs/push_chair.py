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
must be read from the point cloud (state observations add them, for state baselines; so does
``privileged=True``, for a gauge).

Its speed, point counts and physics checks are in docs/tasks.md.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
from mani_skill.utils.structs import Articulation, Pose

from bagbc.envs.objects import episode_objects
from bagbc.envs.chair_expert import CONTROL_MODE as EXPERT_CONTROL_MODE
from bagbc.envs.chair_expert import back_grip_local, solve_push_chair
from bagbc.envs.chairs import SPLIT_IDS, ChairSpec, base_boxes, generate, seat_boxes
from bagbc.envs.mobile_scene import (BUILD_SPOTS, QZ, MobileDualArmEnv, add_boxes, box_quat, robot_behind, tilt_angle,
                                     yaw_quat)
from bagbc.registry import register_task
from bagbc.sim.groups import ROBOT, GroupSpec

GOAL_RADIUS = 0.15
MAX_TILT = 0.05 * np.pi
MAX_LIN_SPEED, MAX_ANG_SPEED = 0.1, 0.2
CHAIR_DISTANCE = (0.8, 1.2)
ROBOT_DISTANCE = (0.8, 1.2)
FACING_RANGE = 0.4 * np.pi
#: Rubber-like casters on the floor.
WHEEL_FRICTION = 0.6
def build_chair(scene, spec: ChairSpec, name: str, scene_idx: int):
    """Builds the chair articulation in one sub-scene (placed out of the way until an episode places it)."""
    b = scene.create_articulation_builder()
    b.disable_self_collisions = True  # wheels turn inside their forks, the seat sleeve over the post
    b.set_scene_idxs([scene_idx])
    b.initial_pose = sapien.Pose(p=[*BUILD_SPOTS["object"], 0.002])
    base = b.create_link_builder()
    base.set_name("base")
    add_boxes(base, base_boxes(spec), spec.base_mass, spec.frame_color)
    seat = b.create_link_builder(base)
    seat.set_name("seat")
    seat.set_joint_name("swivel")
    seat.set_joint_properties("continuous", limits=[[-np.inf, np.inf]],
                              pose_in_parent=sapien.Pose(p=[0, 0, spec.swivel_z], q=QZ),
                              pose_in_child=sapien.Pose(q=QZ), damping=spec.swivel_damping)
    add_boxes(seat, seat_boxes(spec), spec.seat_mass, spec.seat_color)
    c = spec.caster
    rubber = sapien.physx.PhysxMaterial(static_friction=WHEEL_FRICTION, dynamic_friction=WHEEL_FRICTION,
                                        restitution=0.0)
    wheel_render = sapien.render.RenderMaterial(base_color=[*spec.wheel_color, 1.0])
    axle_q = box_quat(yaw=np.pi / 2)  # the joint's x-axis onto the fork's y
    for i, a in enumerate(spec.leg_angles()):
        fork = b.create_link_builder(base)
        fork.set_name(f"caster{i}")
        fork.set_joint_name(f"casterjoint{i}")
        pivot = [float(spec.leg_reach * np.cos(a)), float(spec.leg_reach * np.sin(a)), float(c.pivot_z)]
        yaw = sapien.Pose(q=box_quat(yaw=float(a)))
        fork.set_joint_properties("continuous", limits=[[-np.inf, np.inf]],
                                  pose_in_parent=sapien.Pose(p=pivot) * yaw * sapien.Pose(q=QZ),
                                  pose_in_child=sapien.Pose(q=QZ), damping=c.swivel_damping)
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
    b.add_cylinder_visual(radius=radius, half_length=0.001, pose=sapien.Pose(p=[0, 0, 0.003], q=QZ),
                          material=sapien.render.RenderMaterial(base_color=[0.9, 0.15, 0.1, 1.0]))
    b.initial_pose = sapien.Pose(p=[*BUILD_SPOTS["goal"], 0.0])
    return b.build_kinematic(name=name)


def chair_object(env) -> str:
    """The episode's chair, e.g. 'chair-3' (the first sub-scene's, with several)."""
    return env.unwrapped.bagbc_object_id[0]


#: The challenge's episode limit: the env's and evaluation's (see TaskSpec.step_limit).
STEP_LIMIT = 200

#: The challenge's three masks: the chair (all its links), the target marker, the robot.
CHAIR_GROUPS = GroupSpec(("chair", "target", "robot"), (("@attr:chair_links",), ("target",), ROBOT))


@register_task("BagbcPushChair-v1", expert=solve_push_chair, expert_control_mode=EXPERT_CONTROL_MODE, groups=CHAIR_GROUPS, splits=SPLIT_IDS,
               object_name=chair_object, step_limit=STEP_LIMIT)
@register_env("BagbcPushChair-v1", max_episode_steps=STEP_LIMIT)
class PushChairEnv(MobileDualArmEnv):
    """Push the swivel chair onto the target marker (see the module doc)."""

    split_ids = SPLIT_IDS

    def _load_objects(self, options: dict):
        ids = episode_objects(self._batched_episode_rng, self.object_ids, options)
        self.specs: list[ChairSpec] = [generate(int(i)) for i in ids]
        chairs = [build_chair(self.scene, spec, f"chair{i}", i) for i, spec in enumerate(self.specs)]
        self.chairs = chairs
        self.chair = Articulation.merge(chairs, name="chair")
        self.add_to_state_dict_registry(self.chair)
        #: every link of the episode's chair, in every sub-scene (the chair mask)
        self.chair_links = [link for art in chairs for link in art.links]
        self.target = build_target(self.scene)
        self.bagbc_object_id = [f"chair-{s.chair_id}" for s in self.specs]
        #: where the chair expert grips (the top of its highest centred back panel), in the seat's frame
        self.grip_local = torch.as_tensor(np.stack([back_grip_local(s) for s in self.specs]), dtype=torch.float32)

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
            self.chair.set_pose(Pose.create_from_pq(p=p, q=yaw_quat(base_yaw)))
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
            xy, yaw = robot_behind(u[:, 4:7], chair_xy, phi, ROBOT_DISTANCE)
            self._place_robot(env_idx, xy, yaw)

    # -- task logic -------------------------------------------------------------------------------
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
        if self.privileged_obs:  # privileged state: state baselines, or privileged=True (a gauge)
            seat = self.seat_poses()
            obs.update(chair_pose=self.chair.pose.raw_pose, target_pos=self.target.pose.p,
                       chair_vel=self.chair.root_linear_velocity, seat_pose=seat.raw_pose,
                       chair_grip=(seat * Pose.create_from_pq(p=self.grip_local.to(seat.p.device))).p)
            # what the expert's rule computes from them, in the base's frame (the base's velocity
            # actions are in it): the grip from the base and from the left tool, the chair's offset
            # to the target and its velocity, the seat's heading; and the base's heading
            base = self.agent.base_pose()
            c, sn = torch.cos(base[:, 2]), torch.sin(base[:, 2])

            def ego(v):  # world xy (B, 2) -> the base's frame
                return torch.stack([c * v[:, 0] + sn * v[:, 1], -sn * v[:, 0] + c * v[:, 1]], 1)

            grip, tcp = obs["chair_grip"], self.agent.tcps["left"].pose.p
            seat_x = quaternion_to_matrix(seat.q)[:, :2, 0]
            obs.update(ego_grip_base=torch.cat([ego(grip[:, :2] - base[:, :2]), grip[:, 2:]], 1),
                       ego_grip_tcp=torch.cat([ego(grip[:, :2] - tcp[:, :2]), grip[:, 2:] - tcp[:, 2:]], 1),
                       ego_chair_target=ego(self.target.pose.p[:, :2] - self.chair.pose.p[:, :2]),
                       ego_chair_vel=ego(self.chair.root_linear_velocity[:, :2]), ego_seat_x=ego(seat_x),
                       base_yaw_cs=torch.stack([c, sn], 1))
        return obs

    def seat_poses(self) -> Pose:
        """The seat link's pose in every sub-scene (it turns on the swivel, so the chair's root pose
        does not give it)."""
        raw = [next(link for link in art.links if link.name.endswith("seat")).pose.raw_pose for art in self.chairs]
        return Pose.create_from_pq(p=torch.cat(raw)[:, :3], q=torch.cat(raw)[:, 3:])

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
