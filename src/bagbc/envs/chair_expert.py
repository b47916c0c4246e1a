"""A state-feedback expert for ``BagbcPushChair-v1``: the base pushes the chair onto the target.

As the cabinet expert (:mod:`bagbc.envs.cabinet_expert`), every action is a function of the
current privileged state (the chair's position, the target's, the base's pose and the chair's
velocity), with one strategy for every chair and no phases on a clock: the same state always
gets the same action.

The rule: the push direction ``d`` is the unit vector from the chair to the target, recomputed
every step. The base aims at the point ``behind`` the chair on that line, the chair's reach plus
the base's half length back (farther back while the base is off the line, so that it comes round
behind the chair before it touches it), facing ``d``. Its velocity along ``d`` is the speed wanted
of the chair (the speed from which it would coast to a stop on the target, capped) plus a gain times how
far the base is from ``behind``: far from the chair it closes in fast; in contact the base cannot
reach ``behind`` (the chair is in the way) and pushes at the wanted speed. Across ``d`` it steers
toward the line, so a chair that drifts sideways turns the push line through it toward the target
(the base comes round behind it again). The arms stay tucked (their delta actions are 0), the
grippers open, the torso down: the base's front face is the bumper.

It drives ``pd_joint_delta_pos`` (base velocities in the base's frame).
"""

from __future__ import annotations

import numpy as np

#: The control mode this expert drives in.
CONTROL_MODE = "pd_joint_delta_pos"
#: The base's half length (its front face is this far ahead of its centre, m).
BASE_HALF, BASE_WIDTH, BASE_TOP = 0.3, 0.26, 0.31
#: The chair's speed wanted is what lets it coast to a stop at the target at a deceleration of
#: COAST_DECEL (m/s^2; rolling resistance slows the chairs by 0.13-0.3 m/s^2 from 0.5 m/s),
#: capped at MAX_SPEED (m/s): a chair the base can no longer keep up with stops short, not beyond.
COAST_RATE, COAST_MARGIN, MAX_SPEED = 0.3, 0.1, 0.35
#: Gains on the base's position error along and across the push line (1/s), the most the
#: approach may ask (m/s), and the yaw gain (rad/s per rad).
ALONG_GAIN, ACROSS_GAIN, MAX_APPROACH, YAW_GAIN = 1.5, 2.5, 0.6, 3.0
#: Gain (1/s) on the chair centre's sideways offset from the base's axis.
CENTRE_GAIN = 1.0
#: Distance (m) from the target at which the chair counts as arrived: the base stops pushing.
ARRIVED = 0.04

#: The arms' pose while pushing (each arm's 7 joints): raised, out of the way of the chair's back,
#: so that the chair touches only the base's front face (with the tucked arms of the rest pose the
#: chair's back met one hand first: a single high contact that could not steer the chair).
ARM_POSE = np.array([0.0, -0.5, 0.0, -0.5, 0.0, 1.5, np.pi / 4])
ARM_STEP = 0.1  # rad per unit of arm action (the Panda's delta limit)
ARMS = {"left": slice(0, 7), "right": slice(8, 15)}
LEFT_GRIPPER, RIGHT_GRIPPER, BASE = 7, 15, slice(17, 20)
YAW_SCALE = 1.57  # the base's yaw action is normalised: 1 -> 1.57 rad/s


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def _shape_corners(shape) -> np.ndarray:
    """(8, 3) corners of a collision box (or a capsule's bounding box) in its link's frame."""
    if hasattr(shape, "half_size"):
        half = np.asarray(shape.half_size, float)
    else:  # a capsule along its x-axis
        half = np.array([shape.half_length + shape.radius, shape.radius, shape.radius])
    signs = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], float) * 2 - 1
    pose = shape.local_pose
    return signs * half @ pose.to_transformation_matrix()[:3, :3].T + np.asarray(pose.p, float)


def chair_points(env) -> np.ndarray:
    """(N, 3) the corners of every collision shape of the chair (env 0), in the world."""
    u = env.unwrapped
    cache = getattr(u, "_bagbc_chair_corners", None)
    if cache is None or cache[0] is not u.chairs[0]:
        links = u.chairs[0].links
        cache = (u.chairs[0], [(link, np.concatenate([_shape_corners(sh) for sh in link._objs[0].get_collision_shapes()]))
                               for link in links])
        u._bagbc_chair_corners = cache
    out = []
    for link, local in cache[1]:
        m = link.pose.sp.to_transformation_matrix()
        out.append(local @ m[:3, :3].T + m[:3, 3])
    return np.concatenate(out)


def read_state(env) -> dict:
    """What the expert reads (env 0 of the batch)."""
    u = env.unwrapped
    base = u.agent.base_pose()[0].cpu().numpy().astype(float)
    qpos = u.agent.robot.get_qpos()[0].cpu().numpy().astype(float)
    names = [j.name for j in u.agent.robot.active_joints]
    arms = {side: qpos[[names.index(f"{side}_panda_joint{i}") for i in range(1, 8)]] for side in ARMS}
    return dict(chair=u.chair.pose.p[0, :2].cpu().numpy().astype(float), arms=arms,
                target=u.target.pose.p[0, :2].cpu().numpy().astype(float),
                base=base, points=chair_points(env))


def expert_action(s: dict) -> np.ndarray:
    """The expert's ``pd_joint_delta_pos`` action (20,) for one state read by :func:`read_state`."""
    chair, target, base = s["chair"], s["target"], s["base"]
    to_target = target - chair
    dist = float(np.linalg.norm(to_target))
    d = to_target / max(dist, 1e-6)
    yaw = base[2]
    h = np.array([np.cos(yaw), np.sin(yaw)])
    hp = np.array([-h[1], h[0]])
    rel = chair - base[:2]
    xc, yc = float(rel @ h), float(rel @ hp)  # the chair's centre in the base's frame
    # the gap: how far the chair's nearest low point (what the front face touches) lies ahead of the face
    pts = s["points"]
    low = pts[pts[:, 2] < BASE_TOP + 0.02, :2] - base[:2]
    ahead, side = low @ h, low @ hp
    band = np.abs(side) < BASE_WIDTH
    gap = float(ahead[band].min()) - BASE_HALF if band.any() else xc - BASE_HALF - 0.3
    speed = 0.0 if dist < ARRIVED else min(COAST_RATE * (dist + COAST_MARGIN), MAX_SPEED)
    v_world = speed * d + min(ALONG_GAIN * max(gap, 0.0), MAX_APPROACH) * h + CENTRE_GAIN * yc * hp
    v_base = np.array([v_world @ h, v_world @ hp])
    yaw_err = _wrap(float(np.arctan2(rel[1], rel[0])) - yaw)
    a = np.zeros(20, dtype=np.float32)
    a[[LEFT_GRIPPER, RIGHT_GRIPPER]] = 1.0  # open, as the rest pose
    for side, idx in ARMS.items():
        a[idx] = np.clip((ARM_POSE - s["arms"][side]) / ARM_STEP, -1, 1)
    a[BASE] = [*np.clip(v_base, -1, 1), np.clip(YAW_GAIN * yaw_err / YAW_SCALE, -1, 1)]
    return a


def solve_push_chair(env, seed=None, max_steps: int | None = None):
    """Reset with ``seed`` and push until success or the step limit; returns the last step's
    results (the last one's info says whether it succeeded), as the other experts do."""
    import torch

    env.reset(seed=seed)
    if env.unwrapped.control_mode != CONTROL_MODE:
        raise RuntimeError(f"the chair expert drives {CONTROL_MODE}, the env is in {env.unwrapped.control_mode}")
    limit = max_steps or env.spec.max_episode_steps or 200
    res = None
    for _ in range(limit):
        res = env.step(torch.as_tensor(expert_action(read_state(env))[None]))
        if bool(res[-1]["success"].item()):
            break
    return res
