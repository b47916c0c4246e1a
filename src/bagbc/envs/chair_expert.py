"""A state-feedback expert for ``BagbcPushChair-v1``: the base's front face pushes the chair
toward the target. NOT yet reliable: see "Measured" below.

As the cabinet expert (:mod:`bagbc.envs.cabinet_expert`), every action is a function of the
current privileged state (the chair's position, velocity and collision shapes, the target's
position, the base's pose, the arm joints), with one rule for every chair and no phases on a
clock: the same state always gets the same action.

The rule, each step: ``d`` is the unit vector from the chair to the target. The base turns to
face ``d`` (the turning fades out within :data:`TURN_FADE` of the target, where ``d`` swings);
it drives forward at the speed wanted of the chair, ``COAST_RATE * (distance + COAST_MARGIN)``
capped at :data:`MAX_SPEED` (the profile a chair slowing by its rolling resistance alone, at
rate ``COAST_RATE``, would follow), plus a closing speed proportional to the gap between the
base's front face and the nearest low point of the chair (read from the chair's collision
shapes), the closing only while the chair runs slower than wanted; it stops once the chair is
within :data:`ARRIVED` of the target or past it. Both arms go to :data:`ARM_POSE` (raised, out
of the way of the chair's back) at the Panda's delta rate; the grippers stay open, the torso down.

It drives ``pd_joint_delta_pos`` (base velocities in the base's frame).

Measured (``python benchmarks/mobile_expert_check.py --tasks chair``, seeds 0..19, niced on the
2-core machine, ~15 s a split): training chairs 5/20, test chairs 13/20; successful episodes
92-170 steps (of 200); still steps 0% (every action moves something: the base's command never
reaches 0 before success). Most successes end at 0.14-0.15 m: the chair enters the 0.15 m circle
while moving slower than the task's "static" 0.1 m/s, which counts.

What limits it (seeds 0..9 of the training split, measured with the contact forces between the
base and the chair): the chair is rarely pushed, it mostly coasts. Of the steps on which it
moved faster than 0.05 m/s, 1044 of 1362 (77%) had no contact with the base: each contact
launches the chair ahead at about the base's speed and the light rolling resistance (chairs coast
with a decay rate down to ~0.2 /s, so from 0.1 m/s they roll another ~0.5 m) lets it run on.
A pusher can only push: it cannot brake a coasting chair, nor turn one, so the chair stops
short, or rolls past the target, or past its side (while in contact, the chair's velocity is
within a median 15 degrees, 90th percentile 28, of the base's heading: the casters resist a
change of direction). Variants tried, training split 0..19, in the order tried: "stay
behind the chair on the target line, facing it", arms tucked as at rest, 2/20 (the chair's back
met one hand first: a single high contact that could not steer it); the same with a gap-closing
approach read from the chair's shapes 2/20 (approaching at up to 0.6 m/s, the impact launched
chairs at 0.63 m/s); facing the chair's centre instead of ``d`` 0/20; the arms raised 3/20; the
rule above with sideways centring gains 0 / 0.4 and yaw gains 1 / 3: 3-5/20 (kept: 0 and 1). What would
lift it: holding the chair (a gripper on the back or the post, so that the base can brake it),
which needs arm inverse kinematics this expert does not have yet.
"""

from __future__ import annotations

import numpy as np

#: The control mode this expert drives in.
CONTROL_MODE = "pd_joint_delta_pos"
#: The base's half length (its front face is this far ahead of its centre, m).
BASE_HALF, BASE_WIDTH, BASE_TOP = 0.3, 0.26, 0.31
#: The chair's speed wanted, COAST_RATE * (distance + COAST_MARGIN) capped at MAX_SPEED (m/s):
#: a chair whose rolling resistance slows it at a rate of at least COAST_RATE (1/s) stays against
#: the base all the way, and passes 0.12 m from the target at 0.09 m/s (under "static"'s 0.1).
COAST_RATE, COAST_MARGIN, MAX_SPEED = 0.2, 0.33, 0.35
#: Gain (1/s) on the gap between the base's front face and the chair, the most the closing may add
#: (m/s), and the yaw gain (rad/s per rad).
ALONG_GAIN, MAX_APPROACH, YAW_GAIN = 1.0, 0.4, 1.0
#: Gain (1/s) on the chair centre's sideways offset from the base's axis.
CENTRE_GAIN = 0.0
#: Distance (m) from the target at which the chair counts as arrived: the base stops pushing.
ARRIVED = 0.04
#: Distance (m) over which the turning toward the push direction fades out near the target.
TURN_FADE = 0.25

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
                chair_vel=u.chair.root_linear_velocity[0, :2].cpu().numpy().astype(float),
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
    ahead_of_chair = float(to_target @ h)  # < 0: the chair has passed the target
    speed = 0.0 if dist < ARRIVED or ahead_of_chair < 0 else min(COAST_RATE * (dist + COAST_MARGIN), MAX_SPEED)
    # close the gap only while the chair runs slower than wanted (catching up with a chair that
    # coasts faster would kick it on)
    closing = min(ALONG_GAIN * max(gap, 0.0), MAX_APPROACH) if float(s["chair_vel"] @ h) < speed else 0.0
    v_world = (speed + closing) * h + CENTRE_GAIN * yc * hp
    v_base = np.array([v_world @ h, v_world @ hp])
    yaw_err = _wrap(float(np.arctan2(d[1], d[0])) - yaw)
    a = np.zeros(20, dtype=np.float32)
    a[[LEFT_GRIPPER, RIGHT_GRIPPER]] = 1.0  # open, as the rest pose
    for side, idx in ARMS.items():
        a[idx] = np.clip((ARM_POSE - s["arms"][side]) / ARM_STEP, -1, 1)
    # near the target the push direction swings with every centimetre: turn less there
    turn = YAW_GAIN * yaw_err * float(np.clip((dist - ARRIVED) / TURN_FADE, 0.0, 1.0))
    a[BASE] = [*np.clip(v_base, -1, 1), np.clip(turn / YAW_SCALE, -1, 1)]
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
