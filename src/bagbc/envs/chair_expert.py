"""A state-feedback expert for ``BagbcPushChair-v1``: the robot grips the top of the chair's back
with its left hand, then drives the base so that the held chair goes onto the target and stops.

As the cabinet expert (:mod:`bagbc.envs.cabinet_expert`), every action is a function of the
current privileged state (the chair's pose, shapes and seat, the target, the robot's joints),
with one rule for every chair and no phases on a clock: the same state always gets the same action.

The rule, each step (the grip: the top edge's centre of the chair's highest centred back
panel, :func:`back_grip_local`):

- the torso rises to :data:`TORSO_LIFT`; the right arm goes to :data:`ARM_POSE` (raised, out of
  the chair's way); the left tool goes, by inverse kinematics on the robot's own model at the
  current joints (SAPIEN's Pinocchio model, the left arm's 7 joints), toward a point above the
  grip, hand down, fingers closing across the back; as it lines up above the grip it descends
  onto it (a continuous function of the misalignment, as the cabinet expert's), and at the grip
  it closes; moves are cut into steps of at most :data:`TOOL_STEP`;
- until the fingers hold the back, the base faces the seat's front (so it stands behind the
  back, the fingers closing along its own heading, the same geometry for every chair) and drives
  to where the grip lies :data:`REACH_AHEAD` ahead of it and :data:`REACH_SIDE` to its left,
  never closer to the chair's low parts than :data:`FACE_CLEARANCE` (farther while it is off
  sideways, so that its corners do not sweep into the chair);
- once they hold it (fingers closed on something, the tool at the grip), the base carries the
  chair: its velocity is ``CARRY_GAIN`` times the chair's offset from the target (capped at
  :data:`MAX_CARRY`), without turning, so that the chair comes to rest on the target.

It drives ``pd_joint_delta_pos`` (arm joints and torso as deltas, base velocities in its frame).

Its success on each split, and the variants measured on the way to it, are in docs/tasks.md.
"""

from __future__ import annotations

import numpy as np
from transforms3d.quaternions import mat2quat, quat2mat

#: The control mode this expert drives in.
CONTROL_MODE = "pd_joint_delta_pos"
#: The base's front face (m ahead of its centre), half width, top height.
BASE_HALF, BASE_WIDTH, BASE_TOP = 0.3, 0.26, 0.31
#: Where the base stands for the grasp: the grip this far ahead of its centre and this far to the
#: left (m); the torso's lift (m).
REACH_AHEAD, REACH_SIDE, TORSO_LIFT = 0.55, 0.12, 0.25
#: The pre-grasp point lies this far above the grip; the tool centre goes this far below the edge.
PREGRASP_UP, GRASP_DEPTH = 0.15, 0.03
#: Tool position errors (m): below ALIGN_TOL (sideways) it descends, below GRASP_TOL it closes.
ALIGN_TOL, GRASP_TOL = 0.02, 0.015
#: The most the tool's target moves ahead of the tool in one step (m).
TOOL_STEP = 0.04
#: Finger opening (m, each finger's joint): below CLOSED_Q closed on the back (the backs are
#: 35-62 mm thick across), below EMPTY_Q closed on nothing.
CLOSED_Q, EMPTY_Q = 0.036, 0.004
#: Base gains: position (1/s), the speed cap while approaching (m/s), the yaw gain (rad/s per rad),
#: the least gap (m) kept between the base's front face and the chair's low parts.
BASE_GAIN, MAX_APPROACH, YAW_GAIN, FACE_CLEARANCE = 2.0, 0.5, 2.0, 0.03
#: While approaching, the gap is measured over the face's width plus SIDE_MARGIN each side (m),
#: and the base keeps LATERAL_BACKOFF (m per m) farther back per metre of its sideways error.
SIDE_MARGIN, LATERAL_BACKOFF = 0.1, 1.0
#: Carrying: velocity per metre of the chair's offset from the target (1/s) and its cap (m/s).
CARRY_GAIN, MAX_CARRY = 1.6, 0.5
#: The free arm's pose (7 joints): raised, out of the way of the chair's back.
ARM_POSE = np.array([0.0, -0.5, 0.0, -0.5, 0.0, 1.5, np.pi / 4])
ARM_STEP, TORSO_STEP = 0.1, 0.05  # rad / m per unit of action (the delta limits)
GRIP_ARM, FREE_ARM = "left", "right"
ARMS = {"left": slice(0, 7), "right": slice(8, 15)}
GRIPPER = {"left": 7, "right": 15}
TORSO, BASE = 16, slice(17, 20)
YAW_SCALE = 1.57  # the base's yaw action is normalised: 1 -> 1.57 rad/s


def wrap_angle(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def shape_corners(shape) -> np.ndarray:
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
        shapes = [(link, [shape_corners(sh) for sh in link._objs[0].get_collision_shapes()]) for link in links]
        cache = (u.chairs[0], [(link, np.concatenate(c)) for link, c in shapes])
        u._bagbc_chair_corners = cache
    out = []
    for link, local in cache[1]:
        m = link.pose.sp.to_transformation_matrix()
        out.append(local @ m[:3, :3].T + m[:3, 3])
    return np.concatenate(out)


def back_grip_local(spec) -> np.ndarray:
    """The top edge's centre of the chair's highest centred back panel, in the seat link's frame."""
    from bagbc.envs.chairs import seat_boxes

    best = None
    for b in seat_boxes(spec):
        if b.pitch == 0.0 or b.yaw != 0.0 or abs(b.center[1]) > 1e-9:
            continue  # not a centred back panel
        up = np.array([np.sin(b.pitch), 0.0, np.cos(b.pitch)])  # the panel's +z, pitched
        top = np.asarray(b.center, float) + up * b.half[2]
        if best is None or top[2] > best[2]:
            best = top
    return best


def arm_model(env):
    u = env.unwrapped
    cache = getattr(u, "_bagbc_arm_model", None)
    if cache is None:
        robot = u.agent.robot
        pm = robot._objs[0].create_pinocchio_model()
        tcp = [link.name for link in robot.links].index(f"{GRIP_ARM}_panda_hand_tcp")
        names = [j.name for j in robot.active_joints]
        arms = {side: [names.index(f"{side}_panda_joint{i}") for i in range(1, 8)] for side in ARMS}
        fingers = {side: names.index(f"{side}_panda_finger_joint1") for side in ARMS}
        mask = np.zeros(len(names), dtype=np.int32)
        mask[arms[GRIP_ARM]] = 1
        cache = dict(pm=pm, tcp=tcp, arms=arms, fingers=fingers, mask=mask, torso=names.index("torso_lift_joint"))
        u._bagbc_arm_model = cache
    return cache


def read_state(env) -> dict:
    """What the expert reads (env 0 of the batch), and an inverse-kinematics function of it."""
    import sapien

    u = env.unwrapped
    m = arm_model(env)
    qpos = u.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
    seat = next(link for link in u.chairs[0].links if link.name.endswith("seat")).pose.sp
    seat_R = quat2mat(seat.q)
    tcp = u.agent.tcps[GRIP_ARM].pose.sp

    def ik(p, R) -> np.ndarray:
        q, _, _ = m["pm"].compute_inverse_kinematics(m["tcp"], sapien.Pose(p=p, q=mat2quat(R)), initial_qpos=qpos,
                                                     active_qmask=m["mask"], max_iterations=50)
        return np.asarray(q)[m["arms"][GRIP_ARM]]

    return dict(chair=u.chair.pose.p[0, :2].cpu().numpy().astype(float),
                target=u.target.pose.p[0, :2].cpu().numpy().astype(float),
                base=u.agent.base_pose()[0].cpu().numpy().astype(float), points=chair_points(env),
                grip=np.asarray(seat.p, float) + seat_R @ back_grip_local(u.specs[0]), seat_x=seat_R[:, 0],
                tcp_p=np.asarray(tcp.p, float), tcp_R=quat2mat(tcp.q),
                arms={side: qpos[idx] for side, idx in m["arms"].items()},
                finger=float(qpos[m["fingers"][GRIP_ARM]]), torso=float(qpos[m["torso"]]), ik=ik)


def start_action(s: dict, torso_lift: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What both mobile experts' actions start from: the free arm toward :data:`ARM_POSE` with its
    gripper open, the torso toward ``torso_lift``, the rest zero; with the base's heading ``h`` and
    its left ``hp`` (unit vectors in the world's xy). Returns ``(action (20,), h, hp)``."""
    yaw = s["base"][2]
    h = np.array([np.cos(yaw), np.sin(yaw)])
    hp = np.array([-h[1], h[0]])
    a = np.zeros(20, dtype=np.float32)
    a[GRIPPER[FREE_ARM]] = 1.0
    a[ARMS[FREE_ARM]] = np.clip((ARM_POSE - s["arms"][FREE_ARM]) / ARM_STEP, -1, 1)
    a[TORSO] = np.clip((torso_lift - s["torso"]) / TORSO_STEP, -1, 1)
    return a, h, hp


def grasp_error(s: dict) -> np.ndarray:
    """Where the tool centre must go to grip (:data:`GRASP_DEPTH` below the grip point) minus where it is (3,)."""
    return s["grip"] - np.array([0.0, 0.0, GRASP_DEPTH]) - s["tcp_p"]


def is_holding(s: dict) -> bool:
    """The fingers closed on something (the back), the tool within 4 cm of the grasp point."""
    return bool(EMPTY_Q < s["finger"] < CLOSED_Q and np.linalg.norm(grasp_error(s)) < 0.04)


def expert_action(s: dict) -> np.ndarray:
    """The expert's ``pd_joint_delta_pos`` action (20,) for one state read by :func:`read_state`."""
    chair, target, base = s["chair"], s["target"], s["base"]
    to_target = target - chair
    yaw = base[2]
    a, h, hp = start_action(s, TORSO_LIFT)
    # the grasp: hand down, fingers closing across the back (the sign nearer the hand's current one)
    grasp = s["grip"] - np.array([0.0, 0.0, GRASP_DEPTH])
    closing = np.array([s["seat_x"][0], s["seat_x"][1], 0.0])
    closing /= max(np.linalg.norm(closing), 1e-6)
    if closing @ s["tcp_R"][:, 1] < 0:
        closing = -closing
    approach = np.array([0.0, 0.0, -1.0])
    goal_R = np.stack([np.cross(closing, approach), closing, approach], axis=1)
    tcp = s["tcp_p"]
    err = grasp_error(s)
    holding = is_holding(s)
    gripper = 1.0
    if holding or np.linalg.norm(err) < GRASP_TOL:
        goal, gripper = grasp, -1.0
    else:  # above the grip, descending onto it as the tool lines up over it
        misalign = float(np.linalg.norm(err[:2])) / ALIGN_TOL
        goal = grasp + np.array([0.0, 0.0, PREGRASP_UP * float(np.clip(misalign - 0.5, 0.0, 1.0))])
    step = goal - tcp
    if tcp[2] < goal[2] - 0.03:  # below the goal: rise first, so the hand clears the back's edge
        step[:2] *= 0.3
    n = float(np.linalg.norm(step))
    q_goal = s["ik"](tcp + step * min(1.0, TOOL_STEP / max(n, 1e-9)), goal_R)
    a[ARMS[GRIP_ARM]] = np.clip((q_goal - s["arms"][GRIP_ARM]) / ARM_STEP, -1, 1)
    a[GRIPPER[GRIP_ARM]] = gripper
    if holding:  # carry the chair onto the target, without turning
        v_world = CARRY_GAIN * to_target
        sp = float(np.linalg.norm(v_world))
        if sp > MAX_CARRY:
            v_world *= MAX_CARRY / sp
        turn = 0.0
    else:  # to where the grip lies ahead and to the left, facing the seat's front, clear of the chair's low parts
        want = s["grip"][:2] - REACH_AHEAD * h - REACH_SIDE * hp
        e = want - base[:2]
        pts = s["points"]
        low = pts[pts[:, 2] < BASE_TOP + 0.02, :2] - base[:2]
        ahead, side = low @ h, low @ hp
        band = np.abs(side) < BASE_WIDTH + SIDE_MARGIN
        gap = float(ahead[band].min()) - BASE_HALF if band.any() else 1.0
        # close in only as the sideways error goes (so the base's corners do not sweep into the chair)
        lateral = abs(float(e @ hp))
        fwd = min(BASE_GAIN * float(e @ h), BASE_GAIN * (gap - FACE_CLEARANCE - LATERAL_BACKOFF * lateral))
        v_world = np.clip(fwd, -MAX_APPROACH, MAX_APPROACH) * h + np.clip(BASE_GAIN * float(e @ hp), -MAX_APPROACH,
                                                                           MAX_APPROACH) * hp
        turn = YAW_GAIN * wrap_angle(float(np.arctan2(s["seat_x"][1], s["seat_x"][0])) - yaw)  # behind the back
    a[BASE] = [float(np.clip(v_world @ h, -1, 1)), float(np.clip(v_world @ hp, -1, 1)),
               float(np.clip(turn / YAW_SCALE, -1, 1))]
    return a


def drive_until_success(env, seed, max_steps: int | None, act, name: str):
    """Reset with ``seed`` and step ``act(env)`` (one action) until success or the step limit;
    returns the last step's results (its info says whether it succeeded), as the other experts do.
    The loop of both mobile experts (``name``: which, for the control-mode error)."""
    import torch

    env.reset(seed=seed)
    if env.unwrapped.control_mode != CONTROL_MODE:
        raise RuntimeError(f"the {name} expert drives {CONTROL_MODE}, the env is in {env.unwrapped.control_mode}")
    limit = max_steps or env.spec.max_episode_steps or 200
    res = None
    for _ in range(limit):
        res = env.step(torch.as_tensor(act(env)[None]))
        if bool(res[-1]["success"].item()):
            break
    return res


def solve_push_chair(env, seed=None, max_steps: int | None = None):
    """Reset with ``seed`` and drive the chair expert (:func:`drive_until_success`)."""
    return drive_until_success(env, seed, max_steps, lambda e: expert_action(read_state(e)), "chair")
