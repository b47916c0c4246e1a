"""A state-feedback expert for the cabinet tasks: the action is a function of the current state.

Why feedback and not planned motions: behaviour cloning learns a map from observation to action.
The first expert (mplib screw motions, short pull moves that each end at rest, retries with other
grasp pitches) produced demonstrations that disagree with each other for similar states: a
privileged-state learner cloned them worse the more of them it saw. Here every action is computed from what the scene shows
now (the tool pose, the finger opening, the handle's position, the target part's pose and its
opening), with one grasp rule for every cabinet and no stops between phases, so that the same
state always gets the same action and a cloned policy can represent the expert exactly.

The phases follow from the state, not from a clock:

1. approach: the tool moves to a point in front of the handle along the grasp's approach
   direction (pitched :data:`PITCH` below level, toward the cabinet), turning to the grasp
   orientation on the way, gripper open;
2. insert: once aligned within :data:`ALIGN_TOL`, the tool moves onto the grip;
3. grasp: at the grip the gripper closes (and keeps closing once the fingers have started to);
4. pull: with the fingers closed on the grip, the tool moves along the part's opening direction
   (a drawer's axis; the tangent of a door's arc about its hinge, the hand turning with the door)
   until the part is open past :data:`OPEN_GOAL` of its range; then it holds still.

It drives ``pd_ee_delta_pose`` (translation in the robot's root frame, rotation as a small
rotation vector; ±0.1 m and ±0.1 rad per control step at full scale).
"""

from __future__ import annotations

import numpy as np
from transforms3d.quaternions import mat2quat, qinverse, qmult, quat2axangle, quat2mat

#: The control mode this expert drives in (recorded in the trajectory; convert may convert it).
CONTROL_MODE = "pd_ee_delta_pose"
#: Downward tilt of the approach direction. Expert success on training drawers (20 seeds, standoff
#: 0.08): 25 deg 13/20, 30-35 deg 14/20, 40 deg 15/20, 50 deg 12/20, 60 deg 5/20; steeper grasps
#: hit the handle of the drawer above with the palm.
PITCH = np.deg2rad(40)
#: Distance of the pre-grasp point in front of the grip along the approach (m).
STANDOFF = 0.08
#: Lateral error (m) below which the tool moves in from the pre-grasp point onto the grip.
ALIGN_TOL = 0.012
#: Distance (m) from the grip at which the gripper closes.
GRASP_TOL = 0.012
#: Finger opening (m, each finger's joint) below which the gripper counts as closing/closed.
CLOSED_Q = 0.035
#: Finger opening (m) below which the fingers have closed on nothing (the thinnest grip is 10 mm).
EMPTY_Q = 0.002
#: Orientation error (rad) below which the tool moves in onto the grip.
ROT_TOL = 0.12
#: Open fraction at which the expert stops pulling (success needs 0.9).
OPEN_GOAL = 0.97
#: Gains: action units per metre / per radian of error, and the largest action (of 1) per axis.
POS_GAIN, ROT_GAIN, MAX_POS, MAX_ROT = 25.0, 15.0, 0.35, 1.0
#: How far ahead of the handle (m) the pull aims, and the share of a door's angle the hand's yaw follows.
PULL_LEAD, DOOR_YAW_FOLLOW = 0.04, 0.8
#: Largest action while pulling (0.15: 1.5 cm a step; faster pulls slipped off thin lips).
MAX_PULL = 0.15
#: Finger opening speed (m/s) that counts as reopening (closing fingers bounce at lower speeds).
REOPEN_VEL = 0.05
#: A right-hinged door (hinge on the -y edge) is grasped with the hand turned half a turn about its
#: approach axis (the Panda's two fingers are alike, so the grasp is the same). With the left-hinged
#: grasp, the wrist ran into the Panda's joint limits (joints 5 and 6 at -2.90 and 3.75 rad, limits
#: -2.897 and 3.753) as the hand turned with the door, holding the handle with the door 42-74% open:
#: the expert kept 36 of 67 right-hinged training seeds (0..132) against 64 of 66 left-hinged ones.
#: Turned, it keeps 66 of 67 (all 133 seeds: 130 against 100).
HALF_TURN = np.diag([-1.0, -1.0, 1.0])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def grasp_rotation(toward_robot: np.ndarray, lateral: np.ndarray, pitch: float = PITCH) -> np.ndarray:
    """Rotation matrix of the tool frame (columns: ortho, closing, approach) for a front grasp."""
    approach = -np.cos(pitch) * toward_robot + np.sin(pitch) * np.array([0.0, 0.0, -1.0])
    approach /= np.linalg.norm(approach)
    closing = np.cross(approach, lateral)
    closing /= np.linalg.norm(closing)
    ortho = np.cross(closing, approach)
    return np.stack([ortho, closing, approach], axis=1)


def _clip(v: np.ndarray, limit: float) -> np.ndarray:
    n = np.abs(v).max()
    return v * (limit / n) if n > limit else v


def _rotvec(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """The rotation vector (world frame) turning orientation q_from into q_to."""
    dq = qmult(q_to, qinverse(q_from))
    if dq[0] < 0:
        dq = -dq
    axis, angle = quat2axangle(dq)
    return np.asarray(axis) * angle


class CabinetScene:
    """What the expert reads from the env each step (env 0 of the batch)."""

    def __init__(self, env):
        self.u = env.unwrapped

    def read(self) -> dict:
        u = self.u
        spec = u.specs[0]
        part = spec.parts[u.target_index[0]]
        tcp = u.agent.tcp.pose.sp
        cab = u.cabinet.pose.sp
        R = quat2mat(cab.q)
        qf = u.agent.robot.get_qpos()[0, -2:].cpu().numpy()
        vf = u.agent.robot.get_qvel()[0, -2:].cpu().numpy()
        link = u.target_link.pose.sp
        return dict(spec=spec, part=part, tcp_p=np.asarray(tcp.p, float), tcp_q=np.asarray(tcp.q, float),
                    cab_R=R, handle=np.asarray(u.target_handle[0].pose.sp.p, float), finger=float(qf.mean()), finger_vel=float(vf.mean()),
                    frac=float(u.open_fraction()[0]), link_q=np.asarray(link.q, float),
                    cab_q=np.asarray(cab.q, float), base_p=np.asarray(u.agent.robot.pose.sp.p, float))


def expert_action(s: dict) -> np.ndarray:
    """The expert's pd_ee_delta_pose action (7,) for one state read by :class:`CabinetScene`."""
    R = s["cab_R"]
    toward = R @ np.array([-1.0, 0.0, 0.0])
    lateral = R @ np.array([0.0, 1.0, 0.0])
    door = s["part"].hinge != ""
    # the part's own rotation (doors) relative to the cabinet: turns the pull and the hand
    if door:
        rel = quat2mat(qmult(qinverse(s["cab_q"]), s["link_q"]))
        ang = float(np.arctan2(rel[1, 0], rel[0, 0]))
        Rz = _rot_z(ang)
        toward_part = Rz @ toward
        goal_R = _rot_z(DOOR_YAW_FOLLOW * ang) @ grasp_rotation(toward, lateral)
        if s["part"].hinge == "right":
            goal_R = goal_R @ HALF_TURN
    else:
        toward_part, goal_R = toward, grasp_rotation(toward, lateral)
    approach = goal_R[:, 2]
    rot_err = _rotvec(s["tcp_q"], mat2quat(goal_R))
    handle, tcp = s["handle"], s["tcp_p"]
    err = handle - tcp
    along = float(err @ approach)
    perp = err - along * approach
    near = np.linalg.norm(err) < 0.03
    gripper, limit = 1.0, MAX_POS
    if s["finger"] < EMPTY_Q or (s["finger"] < CLOSED_Q and s["finger_vel"] > REOPEN_VEL and not near):
        # closed on nothing, or reopening after that: open and back off to the pre-grasp point
        target = handle - approach * STANDOFF
    elif s["finger"] < CLOSED_Q and near:  # holding the grip: pull
        gripper = -1.0
        if s["frac"] >= OPEN_GOAL:
            target = tcp
        else:  # along the part's opening direction (a door's: turned with the door)
            target = handle + toward_part * PULL_LEAD
        limit = MAX_PULL
    elif np.linalg.norm(err) < GRASP_TOL:
        target, gripper = handle, -1.0
    else:
        # from the pre-grasp point onto the grip as the tool lines up: a continuous function of the
        # alignment (a sharp switch between the two would be hard to clone)
        misalign = max(float(np.linalg.norm(perp)) / ALIGN_TOL, float(np.linalg.norm(rot_err)) / ROT_TOL)
        target = handle - approach * STANDOFF * float(np.clip(misalign - 0.5, 0.0, 1.0))
    # the controller's one-iteration IK drifts when a large turn and a large move are asked at once
    # (measured: the tool rose and backed off while turning 1.7 rad): move slowly while turning
    dp = _clip(POS_GAIN * (target - tcp), limit * float(np.clip(1.0 - np.linalg.norm(rot_err), 0.15, 1.0)))
    # ManiSkill3 3.0.1 scales the rotation part by rot_lower (-0.1): an action r turns the tool by -0.1 r
    # (measured: action (0, 0, 0.5) for 5 steps turned it by -0.098 rad about z)
    dr = _clip(-ROT_GAIN * rot_err, MAX_ROT)
    return np.concatenate([dp, dr, [gripper]]).astype(np.float32)


def solve_cabinet(env, seed=None, debug=False, vis=False, max_steps: int | None = None):
    """Reset with ``seed`` and drive the expert until success or the step limit; returns the list
    of step results (the last one's info says whether it succeeded), like ManiSkill3's planners."""
    import torch

    env.reset(seed=seed)
    if env.unwrapped.control_mode != CONTROL_MODE:
        raise RuntimeError(f"the cabinet expert drives {CONTROL_MODE}, the env is in {env.unwrapped.control_mode}")
    scene = CabinetScene(env)
    limit = max_steps or env.spec.max_episode_steps or 400
    res = None
    for _ in range(limit):
        a = expert_action(scene.read())
        res = env.step(torch.as_tensor(a[None]))
        if bool(res[-1]["success"].item()):
            break
    return res

