"""``bagbc_dual_panda_mobile``: the ManiSkill Challenge's mobile robot with two Panda arms, as a
ManiSkill3 agent.

A base that moves in the plane through three joints (``root_x_joint`` and ``root_y_joint``
prismatic, ``root_yaw_joint`` revolute, so the base pose in the world is ``qpos[:3]``), a torso on a
prismatic lift (``torso_lift_joint``, 0 to 0.5 m) and two Panda arms with their grippers mounted
upright on the torso's shoulder plate, left (+y) and right (-y), facing the base's +x. The arms are
ManiSkill3's own Panda (``panda_v2.urdf``), composed at run time: its links and joints renamed
``left_panda_*`` / ``right_panda_*``, its meshes referenced where ManiSkill3 installed them; the
URDF text (and an SRDF with the Panda's collision exclusions for both arms) is written once to a
temporary folder (nothing downloaded). Gravity is off for the robot's links (ManiSkill3's way of
balancing passive forces), so the base floats 3 cm above the floor and moves only by its joints.

Cameras: one 128x128 camera (``head_camera``, fov 1.3 rad) on a mast at the back of the base,
1.75 m up, looking 0.7 rad (40 degrees) down along the base's +x: it moves with the base and sees
the tucked hands at the bottom of the picture, the floor from about 0.1 m ahead of the base's
centre to the horizon, so an object 1-2.5 m ahead and a marker beyond it.

Control modes (grippers as the Panda's: one action each, mimic fingers):

- ``pd_joint_delta_pos`` (default): arm joints and the torso lift as delta position targets (the
  Panda's +-0.1 rad per step; the lift +-0.05 m), the base as ego-centric velocities (vx, vy in the
  base frame, m/s in [-1, 1], yaw rate in [-1.57, 1.57] rad/s, ManiSkill3's ``PDBaseVelController``);
- ``pd_joint_delta_pos_all``: every joint a delta position target, the base's x, y (world frame,
  +-0.05 m) and yaw (+-0.1 rad) too;
- ``pd_joint_pos``: absolute arm and lift targets, base velocities as in ``pd_joint_delta_pos``.

Action layout (20 numbers): left arm 7, left gripper 1, right arm 7, right gripper 1, torso 1,
base 3. Agent state: ``qpos`` and ``qvel`` of the 22 active joints (the robot's ``@robot`` mask
covers every link, the mast and camera head included).

The two arms' visual meshes hold 271k triangles; bagbc's fast rendering (``lighten_scene``,
applied by ``make_observed_env``) decimates them to 29.5k, which is what makes point clouds cheap
(its speed: docs/tasks.md). Masses: base 40 kg, torso 10 kg, each Panda
as ManiSkill3's URDF has it (~18 kg). In ``pd_joint_delta_pos`` the base reaches 0.45 m in 1 s at a
0.5 m/s command and turns 0.5 x 1.57 rad in 0.5 s (tests/test_mobile_tasks.py); in
``pd_joint_delta_pos_all`` a +0.05 m step per action moves it ~0.03 m (the PD lags a 20 Hz step).
Note: ManiSkill3 sets a controller's drive properties when the mode is first used and keeps the
drives' targets across a switch; stop the base before switching between base modes.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from copy import deepcopy
from pathlib import Path

import numpy as np
import torch
from mani_skill import PACKAGE_ASSET_DIR
from mani_skill.agents.base_agent import BaseAgent
from mani_skill.agents.controllers import (
    PDBaseVelControllerConfig,
    PDJointPosControllerConfig,
    PDJointPosMimicControllerConfig,
    deepcopy_dict,
)
from mani_skill.agents.registration import register_agent
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.structs import Link

UID = "bagbc_dual_panda_mobile"
PANDA_URDF = Path(PACKAGE_ASSET_DIR) / "robots" / "panda" / "panda_v2.urdf"
SIDES = ("left", "right")
#: Where each arm's link0 sits in the torso frame (the torso frame is at the base's top, z = 0.31 m,
#: at lift 0): so link0 is 0.51 m above the floor at lift 0 and 1.01 m at full lift.
ARM_MOUNT = {"left": (0.0, 0.22, 0.2), "right": (0.0, -0.22, 0.2)}
BASE_TOP = 0.31
TORSO_RANGE = (0.0, 0.5)
CAMERA_MOUNT = (-0.3, 0.0, 1.75)
CAMERA_PITCH = 0.7  # downward (rad)
CAMERA_FOV = 1.3
#: The panoramic rig (``ObsConfig.rig``): the head camera and two more on the same head, turned by
#: these yaws (rad), so that the three see all around the robot, as the challenge's robot's
#: ego-centric cloud from cameras looking all around.
PANORAMIC = {"head_camera_left": 2 * np.pi / 3, "head_camera_right": -2 * np.pi / 3}
#: Each arm's rest pose: tucked (upper arm upright, forearm folded down, hand forward and down),
#: the hands ~0.35 m ahead of the base centre and ~0.64 m up at lift 0, open.
ARM_REST = (0.0, 0.0, 0.0, -2.7, 0.0, 2.7, np.pi / 4, 0.04, 0.04)
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
BASE_JOINTS = ("root_x_joint", "root_y_joint", "root_yaw_joint")
TORSO_JOINT = "torso_lift_joint"
BASE_COLOR = (0.25, 0.27, 0.3)
TORSO_COLOR = (0.55, 0.57, 0.6)


def _box(parent: ET.Element, tag: str, xyz, half, color=None) -> None:
    el = ET.SubElement(parent, tag)
    ET.SubElement(el, "origin", xyz=" ".join(f"{v:.4f}" for v in xyz), rpy="0 0 0")
    geom = ET.SubElement(el, "geometry")
    ET.SubElement(geom, "box", size=" ".join(f"{2 * h:.4f}" for h in half))
    if color is not None:
        mat = ET.SubElement(el, "material", name=f"c{'_'.join(f'{c:.2f}' for c in color)}")
        ET.SubElement(mat, "color", rgba=" ".join(f"{c:.3f}" for c in (*color, 1.0)))


def _link(robot: ET.Element, name: str, mass: float, boxes=(), color=None, com=(0, 0, 0)) -> ET.Element:
    """A link with box visuals and collisions; inertia of a solid box spanning the boxes (rough)."""
    link = ET.SubElement(robot, "link", name=name)
    for xyz, half in boxes:
        _box(link, "visual", xyz, half, color)
        _box(link, "collision", xyz, half)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=" ".join(f"{v:.4f}" for v in com), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=f"{mass}")
    i = mass * 0.05  # ~a 0.5 m body: a sane, positive inertia for links the drives move
    ET.SubElement(inertial, "inertia", ixx=f"{i}", iyy=f"{i}", izz=f"{i}", ixy="0", ixz="0", iyz="0")
    return link


def _joint(robot: ET.Element, name: str, kind: str, parent: str, child: str, xyz=(0, 0, 0), axis=None,
           limits=None) -> None:
    j = ET.SubElement(robot, "joint", name=name, type=kind)
    ET.SubElement(j, "origin", xyz=" ".join(f"{v:.4f}" for v in xyz), rpy="0 0 0")
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)
    if axis is not None:
        ET.SubElement(j, "axis", xyz=" ".join(str(a) for a in axis))
    if limits is not None:
        ET.SubElement(j, "limit", lower=f"{limits[0]}", upper=f"{limits[1]}", effort="1000", velocity="2")
    if kind != "fixed":
        ET.SubElement(j, "dynamics", damping="0", friction="0")


def _panda_arm(robot: ET.Element, side: str, panda: ET.Element) -> None:
    """Copy the Panda's links and joints into ``robot``, each name prefixed ``{side}_``, mesh paths
    made absolute; its link0 fixed to the torso at the side's mount."""
    prefix = f"{side}_"
    mesh_dir = PANDA_URDF.parent
    for el in panda:
        if el.tag not in ("link", "joint"):
            continue
        el = deepcopy(el)
        el.set("name", prefix + el.get("name"))
        for ref in el.iter():
            if ref.tag in ("parent", "child") and "link" in ref.attrib:
                ref.set("link", prefix + ref.get("link"))
            elif ref.tag == "mimic":
                ref.set("joint", prefix + ref.get("joint"))
            elif ref.tag == "mesh":
                ref.set("filename", str(mesh_dir / ref.get("filename")))
        robot.append(el)
    _joint(robot, f"{side}_mount_joint", "fixed", "torso_link", f"{prefix}panda_link0", ARM_MOUNT[side])


def robot_urdf() -> str:
    """The robot's URDF text (deterministic for one ManiSkill3 installation)."""
    panda = ET.parse(PANDA_URDF).getroot()
    robot = ET.Element("robot", name="bagbc_dual_panda_mobile")
    # the base: x, y (prismatic) and yaw (revolute) joints from a fixed root
    _link(robot, "root", 0.1)
    _link(robot, "base_x_link", 1.0)
    _link(robot, "base_y_link", 1.0)
    base_boxes = [((0.0, 0.0, 0.17), (0.3, 0.26, 0.14)),  # body: 3 cm above the floor, top at 0.31 m
                  ((-0.27, 0.0, (BASE_TOP + CAMERA_MOUNT[2]) / 2), (0.02, 0.02, (CAMERA_MOUNT[2] - BASE_TOP) / 2))]
    _link(robot, "base_link", 40.0, base_boxes, BASE_COLOR, com=(0, 0, 0.17))
    _link(robot, "camera_head_link", 0.5, [((0.0, 0.0, 0.0), (0.04, 0.07, 0.035))], BASE_COLOR)
    torso_boxes = [((-0.05, 0.0, -0.025), (0.07, 0.1, 0.225)),  # column, reaching into the base at lift 0
                   ((0.0, 0.0, 0.175), (0.1, 0.3, 0.025))]  # shoulder plate under the arms
    _link(robot, "torso_link", 10.0, torso_boxes, TORSO_COLOR)
    _joint(robot, "root_x_joint", "prismatic", "root", "base_x_link", axis=(1, 0, 0), limits=(-20, 20))
    _joint(robot, "root_y_joint", "prismatic", "base_x_link", "base_y_link", axis=(0, 1, 0), limits=(-20, 20))
    _joint(robot, "root_yaw_joint", "continuous", "base_y_link", "base_link", axis=(0, 0, 1))
    _joint(robot, "camera_head_joint", "fixed", "base_link", "camera_head_link", CAMERA_MOUNT)
    _joint(robot, TORSO_JOINT, "prismatic", "base_link", "torso_link", (0.0, 0.0, BASE_TOP), axis=(0, 0, 1),
           limits=TORSO_RANGE)
    for side in SIDES:
        _panda_arm(robot, side, panda)
    ET.indent(robot)
    return ET.tostring(robot, encoding="unicode")


def robot_srdf() -> str:
    """The Panda's collision exclusions (those SAPIEN reads: reason "Default") for both arms."""
    pairs = [(el.get("link1"), el.get("link2")) for el in ET.parse(PANDA_URDF.with_suffix(".srdf")).getroot()
             if el.tag == "disable_collisions" and el.get("reason", "").lower() == "default"]
    root = ET.Element("robot", name="bagbc_dual_panda_mobile")
    for side in SIDES:
        for a, b in pairs:
            ET.SubElement(root, "disable_collisions", link1=f"{side}_{a}", link2=f"{side}_{b}", reason="Default")
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def robot_urdf_path() -> str:
    """Where the generated URDF lies (and its SRDF beside it), written on first use: a file named by
    the text's hash in the temporary folder, so concurrent processes agree and never half-read one."""
    text, srdf = robot_urdf(), robot_srdf()
    digest = hashlib.sha256((text + srdf).encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / "bagbc-robots"
    path = folder / f"{UID}-{digest}.urdf"
    if not path.exists() or not path.with_suffix(".srdf").exists():
        folder.mkdir(parents=True, exist_ok=True)
        for target, content in ((path.with_suffix(".srdf"), srdf), (path, text)):  # URDF last: it marks done
            tmp = target.with_name(f".{target.name}.{os.getpid()}")
            tmp.write_text(content)
            os.replace(tmp, target)
    return str(path)


def head_camera(uid: str, yaw: float):
    """A 128x128 camera on the head (fov CAMERA_FOV), pitched CAMERA_PITCH down, turned ``yaw`` about
    the head's vertical axis (0: along the base's +x), its eye 5 cm out from the head's centre."""
    d = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    eye = 0.05 * d
    target = eye + np.cos(CAMERA_PITCH) * d - np.array([0.0, 0.0, np.sin(CAMERA_PITCH)])
    pose = sapien_utils.look_at(eye=eye.tolist(), target=target.tolist())
    return CameraConfig(uid, pose, 128, 128, CAMERA_FOV, 0.01, 100, entity_uid="camera_head_link")


@register_agent()
class DualPandaMobile(BaseAgent):
    """The mobile base with a torso lift and two Panda arms (see the module doc)."""

    uid = UID
    fix_root_link = True
    urdf_config = dict(
        _materials=dict(gripper=dict(static_friction=2.0, dynamic_friction=2.0, restitution=0.0)),
        link={f"{side}_panda_{finger}": dict(material="gripper", patch_radius=0.1, min_patch_radius=0.1)
              for side in SIDES for finger in ("leftfinger", "rightfinger")},
    )

    arm_stiffness, arm_damping, arm_force_limit = 1e3, 1e2, 100
    gripper_stiffness, gripper_damping, gripper_force_limit = 1e3, 1e2, 100
    torso_stiffness, torso_damping, torso_force_limit = 1e4, 1e3, 1000
    base_damping, base_force_limit = 1000, 500
    base_pos_stiffness, base_pos_damping, base_pos_force_limit = 1e5, 6e3, 5000

    @property
    def urdf_path(self) -> str:  # generated on first use (see robot_urdf_path)
        return robot_urdf_path()

    #: Its cameras: "head" (one, looking ahead) or "panoramic" (:data:`PANORAMIC`); the env sets it
    #: from its ``camera_rig`` before the sensors are made.
    camera_rig = "head"

    @property
    def _sensor_configs(self):
        extra = PANORAMIC if self.camera_rig == "panoramic" else {}
        return [head_camera("head_camera", 0.0)] + [head_camera(uid, yaw) for uid, yaw in extra.items()]

    def _arm(self, side: str) -> list[str]:
        return [f"{side}_{j}" for j in ARM_JOINTS]

    def _gripper(self, side: str) -> PDJointPosMimicControllerConfig:
        j1, j2 = (f"{side}_{j}" for j in FINGER_JOINTS)
        return PDJointPosMimicControllerConfig(
            [j1, j2], lower=-0.01, upper=0.04, stiffness=self.gripper_stiffness, damping=self.gripper_damping,
            force_limit=self.gripper_force_limit, mimic={j2: {"joint": j1}})

    @property
    def _controller_configs(self):
        arm_delta = {side: PDJointPosControllerConfig(self._arm(side), -0.1, 0.1, self.arm_stiffness,
                                                      self.arm_damping, self.arm_force_limit, use_delta=True)
                     for side in SIDES}
        arm_pos = {side: PDJointPosControllerConfig(self._arm(side), None, None, self.arm_stiffness,
                                                    self.arm_damping, self.arm_force_limit, normalize_action=False)
                   for side in SIDES}
        torso_delta = PDJointPosControllerConfig([TORSO_JOINT], -0.05, 0.05, self.torso_stiffness,
                                                 self.torso_damping, self.torso_force_limit, use_delta=True)
        torso_pos = PDJointPosControllerConfig([TORSO_JOINT], *TORSO_RANGE, self.torso_stiffness,
                                               self.torso_damping, self.torso_force_limit, normalize_action=False)
        base_vel = PDBaseVelControllerConfig(list(BASE_JOINTS), lower=[-1.0, -1.0, -1.57], upper=[1.0, 1.0, 1.57],
                                             damping=self.base_damping, force_limit=self.base_force_limit)
        base_delta = PDJointPosControllerConfig(list(BASE_JOINTS), [-0.05, -0.05, -0.1], [0.05, 0.05, 0.1],
                                                self.base_pos_stiffness, self.base_pos_damping,
                                                self.base_pos_force_limit, use_delta=True)

        def mode(arms, torso, base):
            return dict(left_arm=arms["left"], left_gripper=self._gripper("left"), right_arm=arms["right"],
                        right_gripper=self._gripper("right"), torso=torso, base=base)

        return deepcopy_dict(dict(
            pd_joint_delta_pos=mode(arm_delta, torso_delta, base_vel),
            pd_joint_delta_pos_all=mode(arm_delta, torso_delta, base_delta),
            pd_joint_pos=mode(arm_pos, torso_pos, base_vel),
        ))

    def _after_init(self):
        links = self.robot.links_map
        self.base_link: Link = links["base_link"]
        self.torso_link: Link = links["torso_link"]
        self.tcps: dict[str, Link] = {side: links[f"{side}_panda_hand_tcp"] for side in SIDES}
        self.fingers: dict[str, tuple[Link, Link]] = {
            side: (links[f"{side}_panda_leftfinger"], links[f"{side}_panda_rightfinger"]) for side in SIDES}

    def rest_qpos(self, base_xy=(0.0, 0.0), base_yaw: float = 0.0, torso: float = 0.0) -> torch.Tensor:
        """The robot's qpos (active joints, in the articulation's order) with the base at ``base_xy``
        facing ``base_yaw``, the lift at ``torso`` and both arms tucked (:data:`ARM_REST`)."""
        named = {"root_x_joint": base_xy[0], "root_y_joint": base_xy[1], "root_yaw_joint": base_yaw,
                 TORSO_JOINT: torso}
        for side in SIDES:
            for name, q in zip((*ARM_JOINTS, *FINGER_JOINTS), ARM_REST):
                named[f"{side}_{name}"] = q
        return torch.tensor([float(named[j.name]) for j in self.robot.active_joints], dtype=torch.float32)

    @property
    def base_qpos_index(self) -> list[int]:
        """Where the base's x, y and yaw sit in the qpos (and so in an observation's agent/qpos)."""
        return [int(self.robot.active_joints_map[name].active_index[0]) for name in BASE_JOINTS]

    def base_pose(self) -> torch.Tensor:
        """(B, 3): the base's x, y and yaw in the world (its joints' positions)."""
        return self.robot.get_qpos()[:, self.base_qpos_index]

    def is_static(self, threshold: float = 0.2, base_threshold: float = 0.05) -> torch.Tensor:
        qvel = self.robot.get_qvel()
        idx = self.base_qpos_index
        rest = [i for i in range(qvel.shape[1]) if i not in idx]
        return (qvel[:, rest].abs() <= threshold).all(1) & (qvel[:, idx].abs() <= base_threshold).all(1)

