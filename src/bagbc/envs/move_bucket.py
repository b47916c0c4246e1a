"""``BagbcMoveBucket-v1``: lift a procedural bucket with a ball in it onto a platform, with the
mobile dual-Panda robot (the ManiSkill Challenge's MoveBucket, on bagbc's own buckets).

Each episode draws a bucket id from the split (``split="train" | "val" | "test"``, see
:mod:`bagbc.envs.buckets`) and, from the episode seed: the platform (0.6 x 0.6 x 0.2 m) at the
world origin at a random yaw; the bucket 0.8-1.2 m from its centre in any direction, at a random
yaw, its handle upright, a ball (radius 0.05 m, 0.3 kg) on its bottom; the robot 0.6-0.8 m behind
the bucket (on the far side from the platform, within +-0.1 pi of the line through both), facing
it within +-0.05 pi, arms tucked. Success: the ball in the bucket, the bucket within 0.3 m of the
platform's centre (xy) and resting on its top, tilted less than 0.1 pi, and static (linear speed
< 0.1 m/s, angular < 0.2 rad/s). 200 steps. Masks: bucket (body and handle), platform, robot;
the ball is background. The observation holds the agent state and both hands' poses.

Its speed, point counts and physics checks are in docs/tasks.md.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Articulation, Pose

from bagbc.envs.objects import episode_objects
from bagbc.envs.bucket_expert import CONTROL_MODE as EXPERT_CONTROL_MODE
from bagbc.envs.bucket_expert import solve_move_bucket
from bagbc.envs.buckets import (BALL_MASS, BALL_RADIUS, PLATFORM_HALF, SPLIT_IDS, BucketSpec, body_boxes, generate, handle_boxes,
                                handle_limit)
from bagbc.envs.mobile_scene import (BUILD_SPOTS, QZ, MobileDualArmEnv, add_boxes, box_quat, robot_behind, tilt_angle,
                                     yaw_quat)
from bagbc.registry import register_task
from bagbc.sim.groups import ROBOT, GroupSpec

GOAL_RADIUS = 0.3
MAX_TILT = 0.1 * np.pi
MAX_LIN_SPEED, MAX_ANG_SPEED = 0.1, 0.2
#: How far the bucket's bottom may sit above the platform's top and still rest on it (m).
REST_TOLERANCE = 0.02
BUCKET_DISTANCE = (0.8, 1.2)
ROBOT_DISTANCE = (0.6, 0.8)
PLATFORM_COLOR = (0.45, 0.35, 0.25)


def build_bucket(scene, spec: BucketSpec, name: str, scene_idx: int):
    """Builds the bucket articulation (body, handle) in one sub-scene (out of the way until placed)."""
    b = scene.create_articulation_builder()
    b.set_scene_idxs([scene_idx])
    b.initial_pose = sapien.Pose(p=[*BUILD_SPOTS["object"], 0.002])
    body = b.create_link_builder()
    body.set_name("body")
    walls = body_boxes(spec)
    bottom_r = spec.radius - 0.002
    bottom_volume = np.pi * bottom_r ** 2 * spec.bottom
    density = spec.mass / (sum(w.volume for w in walls) + bottom_volume)
    colour = sapien.render.RenderMaterial(base_color=[*spec.body_color, 1.0])
    bottom_pose = sapien.Pose(p=[0.0, 0.0, spec.bottom / 2], q=QZ)
    body.add_cylinder_collision(pose=bottom_pose, radius=bottom_r, half_length=spec.bottom / 2, density=density)
    body.add_cylinder_visual(pose=bottom_pose, radius=bottom_r, half_length=spec.bottom / 2, material=colour)
    add_boxes(body, walls, density * sum(w.volume for w in walls), spec.body_color)
    handle = b.create_link_builder(body)
    handle.set_name("handle")
    handle.set_joint_name("handlejoint")
    axis = sapien.Pose(q=box_quat(yaw=np.pi / 2))  # the joint's x-axis onto the bucket's y
    limit = handle_limit(spec)
    handle.set_joint_properties("revolute", limits=[[-limit, limit]],
                                pose_in_parent=sapien.Pose(p=[0.0, 0.0, spec.pivot_z]) * axis, pose_in_child=axis,
                                damping=spec.handle_damping)
    add_boxes(handle, handle_boxes(spec), spec.handle_mass, spec.handle_color)
    art = b.build(name=name, fix_root_link=False)
    art.active_joints[0].set_friction(spec.handle_friction)
    return art


def build_platform(scene, name: str = "platform"):
    b = scene.create_actor_builder()
    pose = sapien.Pose(p=[0.0, 0.0, PLATFORM_HALF[2]])
    b.add_box_collision(pose=pose, half_size=list(PLATFORM_HALF))
    b.add_box_visual(pose=pose, half_size=list(PLATFORM_HALF),
                     material=sapien.render.RenderMaterial(base_color=[*PLATFORM_COLOR, 1.0]))
    b.initial_pose = sapien.Pose(p=[*BUILD_SPOTS["goal"], 0.0])
    return b.build_kinematic(name=name)


def build_ball(scene, name: str = "ball"):
    b = scene.create_actor_builder()
    volume = 4 / 3 * np.pi * BALL_RADIUS ** 3
    b.add_sphere_collision(radius=BALL_RADIUS, density=BALL_MASS / volume)
    b.add_sphere_visual(radius=BALL_RADIUS, material=sapien.render.RenderMaterial(base_color=[0.1, 0.3, 0.9, 1.0]))
    b.initial_pose = sapien.Pose(p=[*BUILD_SPOTS["extra"], BALL_RADIUS])
    return b.build(name=name)


def bucket_object(env) -> str:
    """The episode's bucket, e.g. 'bucket-3' (the first sub-scene's, with several)."""
    return env.unwrapped.bagbc_object_id[0]


#: The challenge's episode limit: the env's and evaluation's (see TaskSpec.step_limit).
STEP_LIMIT = 200

#: The challenge's three masks: the bucket (body and handle), the platform, the robot.
BUCKET_GROUPS = GroupSpec(("bucket", "platform", "robot"), (("@attr:bucket_links",), ("platform",), ROBOT))


@register_task("BagbcMoveBucket-v1", expert=solve_move_bucket, expert_control_mode=EXPERT_CONTROL_MODE,
               groups=BUCKET_GROUPS, splits=SPLIT_IDS,
               object_name=bucket_object, step_limit=STEP_LIMIT)
@register_env("BagbcMoveBucket-v1", max_episode_steps=STEP_LIMIT)
class MoveBucketEnv(MobileDualArmEnv):
    """Move the bucket, its ball inside, onto the platform (see the module doc)."""

    split_ids = SPLIT_IDS

    def _load_objects(self, options: dict):
        ids = episode_objects(self._batched_episode_rng, self.object_ids, options)
        self.specs: list[BucketSpec] = [generate(int(i)) for i in ids]
        self.buckets = [build_bucket(self.scene, spec, f"bucket{i}", i) for i, spec in enumerate(self.specs)]
        self.bucket = Articulation.merge(self.buckets, name="bucket")
        self.add_to_state_dict_registry(self.bucket)
        #: every link of the episode's bucket, in every sub-scene (the bucket mask)
        self.bucket_links = [link for art in self.buckets for link in art.links]
        self.platform = build_platform(self.scene)
        self.ball = build_ball(self.scene)
        self.bagbc_object_id = [f"bucket-{s.bucket_id}" for s in self.specs]
        # per sub-scene geometry the success check needs, as tensors
        self._rim_inner = torch.tensor([s.inner_radius_at(s.height) for s in self.specs])
        self._height = torch.tensor([s.height for s in self.specs])

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            u = self._episode_uniform(env_idx, 0.0, 1.0, size=8)
            self.platform.set_pose(Pose.create_from_pq(p=torch.zeros((b, 3)), q=yaw_quat(u[:, 0] * np.pi / 2)))
            phi = u[:, 1] * 2 * np.pi  # the bucket's direction from the platform
            d = BUCKET_DISTANCE[0] + u[:, 2] * (BUCKET_DISTANCE[1] - BUCKET_DISTANCE[0])
            xy = d[:, None] * np.stack([np.cos(phi), np.sin(phi)], 1)
            p = torch.zeros((b, 3))
            p[:, :2] = torch.as_tensor(xy, dtype=torch.float32)
            p[:, 2] = 0.002
            self.bucket.set_pose(Pose.create_from_pq(p=p, q=yaw_quat(u[:, 3] * 2 * np.pi)))
            self.bucket.set_root_linear_velocity(torch.zeros((b, 3)))
            self.bucket.set_root_angular_velocity(torch.zeros((b, 3)))
            for i in env_idx.tolist():
                self.buckets[i].set_qpos(torch.zeros((1, 1)))
                self.buckets[i].set_qvel(torch.zeros((1, 1)))
            ball = p.clone()
            ball[:, 2] = torch.tensor([self.specs[i].bottom for i in env_idx.tolist()]) + BALL_RADIUS + 0.004
            off = torch.as_tensor(np.stack([np.cos(u[:, 4] * 2 * np.pi), np.sin(u[:, 4] * 2 * np.pi)], 1) * 0.02,
                                  dtype=torch.float32)
            ball[:, :2] += off  # a little off centre: the ball rolls to rest against the wall or stays
            self.ball.set_pose(Pose.create_from_pq(p=ball))
            self.ball.set_linear_velocity(torch.zeros((b, 3)))
            self.ball.set_angular_velocity(torch.zeros((b, 3)))
            rxy, ryaw = robot_behind(u[:, 5:8], xy, phi, ROBOT_DISTANCE)
            self._place_robot(env_idx, rxy, ryaw)

    # -- task logic -------------------------------------------------------------------------------
    def ball_in_bucket(self) -> torch.Tensor:
        """(B,) whether the ball's centre lies inside the bucket's wall, below its rim."""
        local = self.bucket.pose.inv() * self.ball.pose
        p = local.p
        radial = torch.linalg.norm(p[:, :2], axis=1)
        return (radial < self._rim_inner.to(p.device)) & (p[:, 2] > 0) & (p[:, 2] < self._height.to(p.device))

    def evaluate(self):
        pose = self.bucket.pose
        platform = self.platform.pose.p
        dist = torch.linalg.norm(pose.p[:, :2] - platform[:, :2], axis=1)
        top = platform[:, 2] + 2 * PLATFORM_HALF[2]
        on_top = (pose.p[:, 2] > top - 0.01) & (pose.p[:, 2] < top + REST_TOLERANCE)
        tilt = tilt_angle(pose.q)
        lin = torch.linalg.norm(self.bucket.root_linear_velocity, axis=1)
        ang = torch.linalg.norm(self.bucket.root_angular_velocity, axis=1)
        in_bucket = self.ball_in_bucket()
        at_target, upright = dist < GOAL_RADIUS, tilt < MAX_TILT
        static = (lin < MAX_LIN_SPEED) & (ang < MAX_ANG_SPEED)
        success = in_bucket & at_target & on_top & upright & static
        return {"success": success, "ball_in_bucket": in_bucket, "at_target": at_target, "on_platform": on_top,
                "upright": upright, "static": static, "bucket_distance": dist, "bucket_tilt": tilt}

    def _get_obs_extra(self, info: dict):
        obs = super()._get_obs_extra(info)
        if self.privileged_obs:  # privileged state: state baselines, or privileged=True (a gauge)
            obs.update(bucket_pose=self.bucket.pose.raw_pose, ball_pos=self.ball.pose.p,
                       platform_pose=self.platform.pose.raw_pose)
        return obs

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        """For logging: hands to the handle, the bucket up and over to the platform, ball kept in."""
        handle = torch.stack([art.links[1].pose.p[0] for art in self.buckets])
        hands = torch.stack([self.agent.tcps[s].pose.p for s in ("left", "right")]).mean(0)
        reach = 1 - torch.tanh(3 * torch.linalg.norm(hands - handle, axis=1))
        move = 1 - torch.tanh(2 * info["bucket_distance"])
        lift = (self.bucket.pose.p[:, 2] / (2 * PLATFORM_HALF[2])).clamp(0, 1)
        reward = reach + 2 * move + lift + info["ball_in_bucket"].float() - info["bucket_tilt"]
        reward[info["success"]] = 6.0
        return reward

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info) / 6.0
