"""A scripted motion-planning expert for the cabinet tasks (ManiSkill3's mplib-based planner).

Grasp the target handle from the front with the hand pitched downward (a level, forward grasp at
handle height is outside the Panda's wrist range here), fingers closing across the grip, then
pull: straight along the drawer's axis in short screw moves, or along an arc about a door's hinge
with the hand's yaw following the door (the planner does not see the cabinet, so every move near it
is a short straight screw motion). A failed attempt restarts the episode with another grasp.
"""

from __future__ import annotations

import numpy as np
import sapien
from transforms3d.quaternions import mat2quat, quat2mat

from bagbc.envs.cabinets import hinge_point

#: (downward tilt of the approach, share of a door's angle the hand's yaw follows), tried in turn
ATTEMPTS = [(np.deg2rad(55), 1.0), (np.deg2rad(60), 1.0), (np.deg2rad(50), 0.7), (np.deg2rad(45), 1.0)]
PULL_STEP = 0.04  # metres per drawer pull move
ARC_STEP = np.deg2rad(8)  # radians per door move
OVERSHOOT = 1.0  # pull to the end of the range (success needs 0.9)


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _grasp_pose(center: np.ndarray, toward_robot: np.ndarray, lateral: np.ndarray, agent, pitch: float) -> sapien.Pose:
    approach = -np.cos(pitch) * toward_robot + np.sin(pitch) * np.array([0.0, 0.0, -1.0])
    approach /= np.linalg.norm(approach)
    closing = np.cross(approach, lateral)
    closing /= np.linalg.norm(closing)
    return agent.build_grasp_pose(approach, closing, center)


def solve_cabinet(env, seed=None, debug=False, vis=False):
    """Try each grasp pitch in turn (each attempt restarts the episode from its seed); returns the
    last step's result of the first success, else -1."""
    res = -1
    for pitch, follow in ATTEMPTS:
        res = _attempt(env, seed, float(pitch), follow, debug, vis)
        if res != -1 and bool(res[-1]["success"].item()):
            return res
    return res


def _attempt(env, seed, pitch: float, yaw_follow: float, debug: bool, vis: bool):
    from mani_skill.examples.motionplanning.panda.motionplanner import PandaArmMotionPlanningSolver

    env.reset(seed=seed)
    u = env.unwrapped
    planner = PandaArmMotionPlanningSolver(env, debug=debug, vis=vis, base_pose=u.agent.robot.pose,
                                           visualize_target_grasp_pose=False, print_env_info=False)
    spec = u.specs[0]
    part = spec.parts[u.target_index[0]]
    cab = u.cabinet.pose.sp
    R = quat2mat(cab.q)
    toward_robot = R @ np.array([-1.0, 0.0, 0.0])
    lateral = R @ np.array([0.0, 1.0, 0.0])
    handle = u.target_handle[0].pose.sp.p.astype(np.float64)
    grasp = _grasp_pose(handle, toward_robot, lateral, u.agent, pitch)

    try:
        if planner.move_to_pose_with_screw(grasp * sapien.Pose([0, 0, -0.08])) == -1:
            if planner.move_to_pose_with_RRTConnect(grasp * sapien.Pose([0, 0, -0.08])) == -1:
                return -1
        if planner.move_to_pose_with_screw(grasp) == -1:
            return -1
        res = planner.close_gripper()
        if spec.kind == "drawer":
            travel = spec.joint_range * OVERSHOOT
            steps = int(np.ceil(travel / PULL_STEP))
            for i in range(1, steps + 1):
                d = travel * i / steps
                res = planner.move_to_pose_with_screw(sapien.Pose(grasp.p + toward_robot * d, grasp.q))
                if res == -1:
                    return -1
        else:
            hinge = (cab * sapien.Pose(hinge_point(spec, part))).p
            sign = -1.0 if part.hinge == "left" else 1.0  # left-hinged doors turn about -z
            total = spec.joint_range * OVERSHOOT
            steps = int(np.ceil(total / ARC_STEP))
            rot0 = quat2mat(grasp.q)
            for i in range(1, steps + 1):
                a = sign * total * i / steps
                p = hinge + _rot_z(a) @ (grasp.p - hinge)
                q = mat2quat(_rot_z(yaw_follow * a) @ rot0)
                res = planner.move_to_pose_with_screw(sapien.Pose(p, q))
                if res == -1:
                    return -1
        return res
    finally:
        planner.close()
