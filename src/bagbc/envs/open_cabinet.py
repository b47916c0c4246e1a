"""``BagbcOpenDrawer-v1`` and ``BagbcOpenDoor-v1``: open one drawer/door of a procedural cabinet.

Each episode draws a cabinet id from the split (``split="train"`` or ``"test"``), a target part,
and a cabinet pose (position jitter and yaw) from the episode seed. Success, as in the ManiSkill
challenge: the target joint is open to at least 90% of its range and the part is nearly static.
The observation holds the agent state and the tool pose only: where the handle is must be read
from the point cloud, whose masks are the target handle, the target link and the robot.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.agents.robots import Panda
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs import Articulation, Link, Pose

from bagbc.envs.objects import episode_objects
from bagbc.envs.cabinet_expert import CONTROL_MODE as EXPERT_CONTROL_MODE
from bagbc.envs.cabinet_expert import solve_cabinet
from bagbc.envs.cabinets import FRONT, SPLIT_IDS, WALL, CabinetSpec, generate, handle_center
from bagbc.registry import register_task
from bagbc.sim.groups import ROBOT, GroupSpec

#: Where the cabinet's base centre sits (x) before jitter: far enough that an opened handle stays
#: reachable (>= ~0.43 m from the robot base), near enough that the closed one is.
CABINET_X = {"drawer": 0.33, "door": 0.30}
OPEN_FRACTION = 0.9
#: Friction of handle grips: a rubbery grip, so a parallel gripper holds it while pulling.
HANDLE_FRICTION = 2.0


def _q_axis(axis: str) -> list[float]:
    """Quaternion turning the joint frame's x-axis (ManiSkill's joint axis) onto ``axis``."""
    s = float(np.sqrt(0.5))
    return {"-x": [0.0, 0.0, 0.0, 1.0], "+z": [s, 0.0, -s, 0.0], "-z": [s, 0.0, s, 0.0]}[axis]


def _box(link, center, half, color, collision: bool = True, material=None) -> None:
    pose = sapien.Pose(p=[float(c) for c in center])
    half = [float(h) for h in half]
    if collision:
        link.add_box_collision(pose=pose, half_size=half, material=material)
    link.add_box_visual(pose=pose, half_size=half, material=sapien.render.RenderMaterial(base_color=[*color, 1.0]))


def _add_handle(link, spec: CabinetSpec, h) -> None:
    """Grip centred at the link origin; posts reach back (+x) to the front surface at x = standoff."""
    c = spec.handle_color
    grip = sapien.physx.PhysxMaterial(static_friction=HANDLE_FRICTION, dynamic_friction=HANDLE_FRICTION, restitution=0)
    _box(link, (0, 0, 0), (h.thickness / 2, h.length / 2, h.thickness / 2), c, material=grip)
    post_len = h.standoff - h.thickness / 2
    post_x = h.thickness / 2 + post_len / 2
    post_half = (post_len / 2, min(0.006, h.length / 4), min(0.006, h.thickness / 2))
    if h.kind == "bar":
        for y in (-(h.length / 2 - post_half[1]), h.length / 2 - post_half[1]):
            _box(link, (post_x, y, 0), post_half, c)
    elif h.kind == "knob":
        _box(link, (post_x, 0, 0), post_half, c)
    else:  # edge lip: a thin plate joins it to the front along its length
        _box(link, (post_x, 0, 0), (post_len / 2, h.length / 2, 0.003), c)


def _drawer(link, spec: CabinetSpec, part) -> np.ndarray:
    """A drawer on its prismatic joint: the front plate and an open tray behind it; returns the
    joint's origin in the body (the front plate's centre)."""
    w, h = part.size
    origin = np.array(part.center)
    q = _q_axis("-x")
    link.set_joint_properties("prismatic", limits=[[0.0, spec.joint_range]],
                              pose_in_parent=sapien.Pose(p=origin, q=q), pose_in_child=sapien.Pose(q=q),
                              damping=spec.damping)
    _box(link, (0, 0, 0), (FRONT / 2, w / 2, h / 2), spec.front_color)  # front plate
    tray_d, tray_h, zb, x0, tc = part.depth - 0.01, h * 0.8, -h / 2 + 0.006, FRONT / 2, spec.body_color
    _box(link, (x0 + tray_d / 2, 0, zb), (tray_d / 2, w / 2 - 0.006, 0.005), tc, True)  # tray bottom
    for y in (w / 2 - 0.008, -w / 2 + 0.008):
        _box(link, (x0 + tray_d / 2, y, zb + tray_h / 2), (tray_d / 2, 0.005, tray_h / 2), tc)
    _box(link, (x0 + tray_d - 0.005, 0, zb + tray_h / 2), (0.005, w / 2 - 0.006, tray_h / 2), tc)
    return origin


def _door(link, spec: CabinetSpec, part) -> np.ndarray:
    """A door plate on its revolute joint; returns the hinge axis's origin in the body (the plate's
    back edge on its hinge side)."""
    w, h = part.size
    origin = np.array([part.center[0] + FRONT / 2, part.center[1] + (w / 2 if part.hinge == "left" else -w / 2),
                       part.center[2]])
    q = _q_axis("-z" if part.hinge == "left" else "+z")
    link.set_joint_properties("revolute", limits=[[0.0, spec.joint_range]],
                              pose_in_parent=sapien.Pose(p=origin, q=q), pose_in_child=sapien.Pose(q=q),
                              damping=spec.damping)
    yc = -w / 2 if part.hinge == "left" else w / 2
    _box(link, (-FRONT / 2, yc, 0), (FRONT / 2, w / 2, h / 2), spec.front_color)
    return origin


def build_cabinet(scene, spec: CabinetSpec, name: str, scene_idx: int):
    """Builds the articulation in one sub-scene; returns (articulation, part links, handle links)."""
    b = scene.create_articulation_builder()
    b.disable_self_collisions = True  # moving parts slide along the body with clearance
    b.set_scene_idxs([scene_idx])
    b.initial_pose = sapien.Pose(p=[CABINET_X[spec.kind], 0, 0])
    W, H, D = spec.width, spec.height, spec.depth
    body = b.create_link_builder()
    body.set_name("body")
    col = spec.body_color
    _box(body, (0, 0, (spec.plinth + WALL) / 2), (D / 2, W / 2, (spec.plinth + WALL) / 2), col)  # base
    _box(body, (0, 0, H - WALL / 2), (D / 2, W / 2, WALL / 2), col)  # top
    _box(body, (0, W / 2 - WALL / 2, H / 2), (D / 2, WALL / 2, H / 2), col)  # left (+y)
    _box(body, (0, -W / 2 + WALL / 2, H / 2), (D / 2, WALL / 2, H / 2), col)  # right
    _box(body, (D / 2 - WALL / 2, 0, H / 2), (WALL / 2, W / 2, H / 2), col)  # back
    if spec.kind == "drawer":
        for part in spec.parts[1:]:  # dividers between drawer slots
            z = part.center[2] - part.size[1] / 2 - WALL / 2 - 0.004
            _box(body, (0, 0, z), (D / 2, W / 2 - WALL, WALL / 2), col)
    parts, handles = [], []
    for i, part in enumerate(spec.parts):
        link = b.create_link_builder(body)
        link.set_name(f"part{i}")
        link.set_joint_name(f"joint{i}")
        origin = _drawer(link, spec, part) if spec.kind == "drawer" else _door(link, spec, part)
        handle = b.create_link_builder(link)
        handle.set_name(f"handle{i}")
        handle.set_joint_name(f"handlejoint{i}")
        hc = handle_center(spec, part) - origin
        handle.set_joint_properties("fixed", limits=[], pose_in_parent=sapien.Pose(p=hc), pose_in_child=sapien.Pose())
        _add_handle(handle, spec, part.handle)
    art = b.build(name=name, fix_root_link=True)
    by_name = {l.name.split("_")[-1]: l for l in art.links}
    for j in art.active_joints:
        j.set_friction(spec.friction)
    for i in range(len(spec.parts)):
        parts.append(by_name[f"part{i}"])
        handles.append(by_name[f"handle{i}"])
    return art, parts, handles


class _CabinetEnv(BaseEnv):
    SUPPORTED_ROBOTS = ["panda"]
    SUPPORTED_REWARD_MODES = ["dense", "normalized_dense", "sparse", "none"]
    agent: Panda
    kind = "drawer"

    def __init__(self, *args, robot_uids="panda", split: str = "train", object_ids=None,
                 robot_init_qpos_noise=0.02, reconfiguration_freq=None, num_envs=1, **kwargs):
        if split not in SPLIT_IDS:
            raise ValueError(f"split must be one of {list(SPLIT_IDS)}, not {split!r}")
        self.split = split
        self.object_ids = tuple(object_ids) if object_ids is not None else SPLIT_IDS[split]
        self.robot_init_qpos_noise = robot_init_qpos_noise
        if reconfiguration_freq is None:  # a new cabinet every episode (one env); fixed per env when batched
            reconfiguration_freq = 1 if num_envs == 1 else 0
        super().__init__(*args, robot_uids=robot_uids, reconfiguration_freq=reconfiguration_freq,
                         num_envs=num_envs, **kwargs)

    @property
    def _default_sensor_configs(self):
        # front-left of the cabinet: sees handles that the default over-the-shoulder camera misses
        pose = sapien_utils.look_at(eye=[-0.32, -0.42, 0.55], target=[0.18, 0.0, 0.12])
        return [CameraConfig("base_camera", pose, 128, 128, 1.2, 0.01, 100)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[-0.5, -0.75, 0.75], target=[0.15, 0.0, 0.15])
        return CameraConfig("render_camera", pose, 512, 512, 1.0, 0.01, 100)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=[-0.615, 0, 0]))

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=self.robot_init_qpos_noise)
        self.table_scene.build()
        rng = self._batched_episode_rng
        ids = episode_objects(rng, self.object_ids, options)
        picks = rng.randint(0, 2**31)
        self.specs: list[CabinetSpec] = [generate(int(i), self.kind) for i in ids]
        cabinets, targets, handles = [], [], []
        for i, spec in enumerate(self.specs):
            art, parts, hs = build_cabinet(self.scene, spec, f"cabinet{i}", i)
            k = int(picks[i]) % len(parts)
            cabinets.append(art)
            targets.append(parts[k])
            handles.append(hs[k])
        self.target_index = [int(p) % len(s.parts) for p, s in zip(picks, self.specs)]
        self.cabinet = Articulation.merge(cabinets, name="cabinet")
        self.add_to_state_dict_registry(self.cabinet)
        self.target_link = Link.merge(targets, name="target_link")
        # a handle sits on a fixed joint, which Link.merge cannot merge: keep one Link per env
        self.target_handle = handles
        self.bagbc_object_id = [f"{self.kind}-{s.cabinet_id}" for s in self.specs]

    def _after_reconfigure(self, options):
        lim = self.target_link.joint.limits  # (b, 1, 2)
        self.joint_low, self.joint_high = lim[..., 0].reshape(-1), lim[..., 1].reshape(-1)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            self.table_scene.initialize(env_idx)
            jitter = np.asarray(self._batched_episode_rng.uniform(-1.0, 1.0, size=(3,))).reshape(self.num_envs, 3)
            jitter = jitter[env_idx.cpu().numpy()]
            p = torch.zeros((b, 3))
            base_x = CABINET_X[self.kind]
            p[:, 0] = base_x + torch.as_tensor(jitter[:, 0], dtype=torch.float32) * 0.02
            p[:, 1] = torch.as_tensor(jitter[:, 1], dtype=torch.float32) * 0.05
            yaw = torch.as_tensor(jitter[:, 2], dtype=torch.float32) * np.deg2rad(10)
            q = torch.stack([torch.cos(yaw / 2), torch.zeros(b), torch.zeros(b), torch.sin(yaw / 2)], 1)
            self.cabinet.set_pose(Pose.create_from_pq(p=p, q=q))
            self.cabinet.set_qpos(self.cabinet.qpos[env_idx] * 0)
            self.cabinet.set_qvel(self.cabinet.qpos[env_idx] * 0)

    # -- task logic -------------------------------------------------------------------------------
    def open_fraction(self) -> torch.Tensor:
        q = self.target_link.joint.qpos.reshape(-1)
        return (q - self.joint_low) / (self.joint_high - self.joint_low)

    def handle_position(self) -> torch.Tensor:
        return torch.cat([h.pose.p for h in self.target_handle])

    def evaluate(self):
        frac = self.open_fraction()
        open_enough = frac >= OPEN_FRACTION
        static = (torch.linalg.norm(self.target_link.angular_velocity, axis=1) <= 1.0) & (
            torch.linalg.norm(self.target_link.linear_velocity, axis=1) <= 0.1)
        return {"success": open_enough & static, "open_enough": open_enough, "open_fraction": frac}

    def _get_obs_extra(self, info: dict):
        obs = dict(tcp_pose=self.agent.tcp.pose.raw_pose)
        if "state" in self.obs_mode:  # privileged state, for state-based baselines only
            obs.update(handle_pos=self.handle_position(), target_pose=self.target_link.pose.raw_pose,
                       open_fraction=info["open_fraction"].unsqueeze(1))
        return obs

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        dist = torch.linalg.norm(self.agent.tcp.pose.p - self.handle_position(), axis=1)
        reach = 1 - torch.tanh(5 * dist)
        frac = info["open_fraction"].clamp(0, 1)
        reward = reach + 3 * frac / OPEN_FRACTION
        reward[info["success"]] = 5.0
        return reward

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info) / 5.0


#: The challenge's three masks; the cabinet's body and other parts are background.
CABINET_GROUPS = GroupSpec(("handle", "target", "robot"), (("@attr:target_handle",), ("@attr:target_link",), ROBOT))


#: The episode limits, the env's and evaluation's (TaskSpec.step_limit): more than the challenge's
#: 200 steps, room for bagbc's expert, whose demonstrations take up to ~250 (drawers) steps.
DRAWER_STEPS = 400
DOOR_STEPS = 500


def cabinet_object(env) -> str:
    """The episode's cabinet, e.g. 'drawer-3' (the first sub-scene's, with several)."""
    return env.unwrapped.bagbc_object_id[0]


@register_task("BagbcOpenDrawer-v1", expert=solve_cabinet, expert_control_mode=EXPERT_CONTROL_MODE,
               groups=CABINET_GROUPS, splits=SPLIT_IDS, object_name=cabinet_object, step_limit=DRAWER_STEPS)
@register_env("BagbcOpenDrawer-v1", max_episode_steps=DRAWER_STEPS)
class OpenDrawerEnv(_CabinetEnv):
    """Open the target drawer of a procedural cabinet to 90% of its travel."""

    kind = "drawer"


@register_task("BagbcOpenDoor-v1", expert=solve_cabinet, expert_control_mode=EXPERT_CONTROL_MODE,
               groups=CABINET_GROUPS, splits=SPLIT_IDS, object_name=cabinet_object, step_limit=DOOR_STEPS)
@register_env("BagbcOpenDoor-v1", max_episode_steps=DOOR_STEPS)
class OpenDoorEnv(_CabinetEnv):
    """Open the target door of a procedural cabinet to 90% of its swing."""

    kind = "door"
