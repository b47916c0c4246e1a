"""What bagbc's mobile dual-arm tasks share: the base env (the robot on a bare floor, one object
from the split per sub-scene, episode draws), the robot's placement behind an object, box-built
links and pose helpers."""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.building.ground import build_ground

from bagbc.envs.mobile_robot import UID as ROBOT_UID
from bagbc.envs.mobile_robot import DualPandaMobile
from bagbc.envs.shapes import Box

ROBOT_ANGLE_RANGE, ROBOT_YAW_RANGE = 0.1 * np.pi, 0.05 * np.pi
#: Where objects are built, before an episode places them: apart from each other and from the robot
#: (whose base starts at the origin), so that nothing overlaps when the simulation starts.
BUILD_SPOTS = {"object": (0.0, 3.0), "goal": (3.0, 3.0), "extra": (-3.0, 3.0)}

#: The quaternion turning a joint frame's x-axis (ManiSkill's joint axis) onto +z.
QZ = [float(np.sqrt(0.5)), 0.0, -float(np.sqrt(0.5)), 0.0]


def box_quat(yaw: float = 0.0, pitch: float = 0.0) -> list[float]:
    """wxyz of Rz(yaw) * Ry(pitch)."""
    cz, sz, cy, sy = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    return [float(cz * cy), float(-sz * sy), float(cz * sy), float(sz * cy)]


def yaw_quat(yaw) -> torch.Tensor:
    yaw = torch.as_tensor(yaw, dtype=torch.float32)
    z = torch.zeros_like(yaw)
    return torch.stack([torch.cos(yaw / 2), z, z, torch.sin(yaw / 2)], -1)


def add_boxes(link, boxes: list[Box], mass: float, color, material=None) -> None:
    """Box collisions and visuals of one link, the link's ``mass`` spread by volume."""
    density = mass / sum(b.volume for b in boxes)
    render = sapien.render.RenderMaterial(base_color=[*color, 1.0])
    for b in boxes:
        pose = sapien.Pose(p=[float(c) for c in b.center], q=box_quat(b.yaw, b.pitch))
        half = [float(h) for h in b.half]
        link.add_box_collision(pose=pose, half_size=half, density=density, material=material)
        link.add_box_visual(pose=pose, half_size=half, material=render)


def tilt_angle(q: torch.Tensor) -> torch.Tensor:
    """(B,) the angle between the body's +z and the world's +z, from wxyz quaternions (B, 4)."""
    w, x, y, z = q.unbind(-1)
    up_z = 1 - 2 * (x * x + y * y)
    return torch.arccos(up_z.clamp(-1, 1))


def yaw_of(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def robot_behind(u: np.ndarray, anchor_xy: np.ndarray, away_angle: np.ndarray, distance: tuple[float, float]):
    """(xy (B, 2), yaw (B,)) from uniforms ``u`` (B, 3) in [0, 1): the robot ``distance`` (low, high)
    from ``anchor_xy`` in the direction ``away_angle`` (within +-0.1 pi), facing the anchor within
    +-0.05 pi."""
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
                 reconfiguration_freq=None, num_envs=1, privileged: bool = False, camera_rig: str = "head", **kwargs):
        """``privileged``: the task's privileged state (what state observations add: the object's
        pose, the target, what the expert reads) in every observation mode, in extra/*, so that a
        point-cloud learner can be given it as agent state: a gauge of whether the points or the
        learner are the limit (the chair gauge). Not for a policy meant to be
        deployed: a real robot has no such state. ``camera_rig``: the robot's cameras, "head" (one
        looking ahead) or "panoramic" (three on its head, 120 degrees apart; ``ObsConfig.rig``)."""
        if split not in self.split_ids:
            raise ValueError(f"split must be one of {list(self.split_ids)}, not {split!r}")
        if camera_rig not in ("head", "panoramic"):
            raise ValueError(f"camera_rig must be 'head' or 'panoramic', not {camera_rig!r}")
        self.camera_rig = camera_rig
        self.split = split
        self.privileged = bool(privileged)
        self.object_ids = tuple(object_ids) if object_ids is not None else self.split_ids[split]
        if reconfiguration_freq is None:  # a new object every episode (one env); fixed per env when batched
            reconfiguration_freq = 1 if num_envs == 1 else 0
        super().__init__(*args, robot_uids=robot_uids, reconfiguration_freq=reconfiguration_freq,
                         num_envs=num_envs, **kwargs)

    @property
    def privileged_obs(self) -> bool:
        """Whether extra/* holds the privileged state: state observations, or ``privileged=True``."""
        return self.privileged or "state" in self.obs_mode

    @property
    def _default_sensor_configs(self):
        return []  # the robot's own head camera

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[2.2, -2.2, 2.4], target=[0.0, 0.0, 0.3])
        return CameraConfig("render_camera", pose, 512, 512, 1.2, 0.01, 100)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose())
        self.agent.camera_rig = self.camera_rig  # read when the sensors are made, after the agent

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

    def _get_obs_extra(self, info: dict):
        return dict(left_tcp_pose=self.agent.tcps["left"].pose.raw_pose,
                    right_tcp_pose=self.agent.tcps["right"].pose.raw_pose)
