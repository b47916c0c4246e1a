"""A state-feedback expert for ``BagbcMoveBucket-v1``: the left hand grips the top of the bucket's
handle, the arm lifts the bucket above the platform's height, the base carries it over the
platform and the arm sets it down there.

As the chair expert (:mod:`bagbc.envs.chair_expert`, whose arm model and shape helpers it uses),
every action is a function of the current privileged state (the bucket's and its handle's
poses and shapes, the platform's pose, the robot's joints), with one rule for every bucket and no
phases on a clock.

The rule, each step (the grip: the centre of the handle's top bar, in the handle's frame):

- the torso stays down (:data:`TORSO_LIFT`: with it raised, reaching down to the handle left the
  arm stretched and its inverse kinematics jumping between solutions), the right arm goes to the
  chair expert's raised pose;
- the left tool goes, by inverse kinematics, toward a point above the grip, hand down, fingers
  closing across the bar; as it lines up above the grip (across the bar within :data:`ALIGN_TOL`)
  it descends onto it, and at the grip it closes;
- until the fingers hold the bar, the base faces along the bucket's x-axis (the sign nearer its
  heading: the bar then runs across the base) and drives to where the grip lies
  :data:`REACH_AHEAD` ahead of it and :data:`REACH_SIDE` to its left, clear of the bucket;
- once the fingers have closed on the bar (the gripper's opening between :data:`EMPTY_Q` and
  :data:`CLOSED_Q`, whatever the handle's angle), the tool rises to where the bucket's bottom
  clears the platform by :data:`LIFT_MARGIN`; once the bottom is above the platform's top the base
  carries it toward the platform's centre (``CARRY_GAIN`` times the tool's offset, capped at
  :data:`MAX_CARRY`, its velocity changing by at most :data:`CARRY_DV` a step, without turning: the
  hanging bucket swings), its front face kept :data:`FACE_CLEARANCE` clear of the platform;
  where the platform stops the base, the arm reaches on toward the centre;
- when the tool is over the platform (within :data:`OVER_TOL` of the centre, or, the base
  stopped by the platform, with the bucket's rim :data:`SET_TOL` inside the edge, or the bucket
  already lowered to within half the lift margin of the top inside the edge) it lowers until the
  bucket rests on the platform, the fingers still closed.

It drives ``pd_joint_delta_pos``.

Its success on each split, and what changed on the way to it, are in docs/tasks.md.
"""

from __future__ import annotations

import numpy as np
from transforms3d.quaternions import mat2quat, quat2mat

from bagbc.envs.chair_expert import (ARM_STEP, ARMS, BASE, BASE_HALF, BASE_WIDTH, GRIP_ARM, GRIPPER, YAW_SCALE,
                                     arm_model, drive_until_success, shape_corners, start_action, wrap_angle)

#: The control mode this expert drives in.
CONTROL_MODE = "pd_joint_delta_pos"
REACH_AHEAD, REACH_SIDE, TORSO_LIFT = 0.55, 0.12, 0.0
#: Above the grip (m) for the pre-grasp; how far below the bar's centre the tool centre goes.
PREGRASP_UP, GRASP_DEPTH = 0.12, 0.015
ALIGN_TOL, GRASP_TOL, ALONG_TOL = 0.015, 0.012, 0.03
TOOL_STEP = 0.04
#: Finger opening (m, each finger's joint): below CLOSED_Q closing or closed on the bar (8-25 mm
#: thick: the fingers stop at 4-12.5 mm), below EMPTY_Q closed on nothing.
CLOSED_Q, EMPTY_Q = 0.016, 0.002
BASE_GAIN, MAX_APPROACH, YAW_GAIN, FACE_CLEARANCE = 2.0, 0.5, 2.0, 0.04
SIDE_MARGIN, LATERAL_BACKOFF = 0.1, 1.0
CARRY_GAIN, MAX_CARRY, CARRY_DV = 1.5, 0.5, 0.03
#: How far the bucket's bottom clears the platform's top while carried (m).
LIFT_MARGIN = 0.06
#: Set down when within OVER_TOL (m) of the platform's centre, or when the base is blocked by the
#: platform (the arm then reaches on) with the bucket's rim SET_TOL (m) inside the platform's
#: edge (both measured at the tool, which the bucket hangs from).
OVER_TOL, SET_TOL = 0.03, 0.05


def _corners_of(link) -> np.ndarray:
    return np.concatenate([shape_corners(sh) for sh in link._objs[0].get_collision_shapes()])


def grip_local(spec) -> np.ndarray:
    """The centre of the handle's top bar, in the handle link's frame."""
    from bagbc.envs.buckets import handle_path

    return np.array([0.0, 0.0, float(handle_path(spec)[:, 1].max())])


def platform_outline(env) -> np.ndarray:
    """(N, 3) points every ~2 cm along the platform box's lower edges, in the world (the gap to the
    base's face needs the edges, not only the corners)."""
    c = platform_corners(env)
    ring = [c[0], c[4], c[6], c[2], c[0]]  # (-,-), (+,-), (+,+), (-,+) at the bottom
    pts = [np.linspace(a, b, 31)[:-1] for a, b in zip(ring[:-1], ring[1:])]
    return np.concatenate(pts)


def platform_corners(env) -> np.ndarray:
    """(8, 3) the platform box's corners in the world."""
    from bagbc.envs.buckets import PLATFORM_HALF

    u = env.unwrapped
    pose = u.platform.pose.sp
    R = quat2mat(pose.q)
    half = np.asarray(PLATFORM_HALF, float)
    signs = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], float) * 2 - 1
    centre = np.asarray(pose.p, float) + np.array([0.0, 0.0, half[2]])
    return centre + (signs * half) @ R.T


def read_state(env) -> dict:
    """What the expert reads (env 0 of the batch), and an inverse-kinematics function of it."""
    import sapien

    from bagbc.envs.buckets import PLATFORM_HALF

    u = env.unwrapped
    m = arm_model(env)
    qpos = u.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
    art = u.buckets[0]
    cache = getattr(u, "_bagbc_bucket_corners", None)
    if cache is None or cache[0] is not art:
        cache = (art, [(link, _corners_of(link)) for link in art.links])
        u._bagbc_bucket_corners = cache
    points = []
    for link, local in cache[1]:
        mat = link.pose.sp.to_transformation_matrix()
        points.append(local @ mat[:3, :3].T + mat[:3, 3])
    handle = art.links[1].pose.sp
    body = art.links[0].pose.sp
    spec = u.specs[0]
    tcp = u.agent.tcps[GRIP_ARM].pose.sp

    def ik(p, R) -> np.ndarray:
        q, _, _ = m["pm"].compute_inverse_kinematics(m["tcp"], sapien.Pose(p=p, q=mat2quat(R)), initial_qpos=qpos,
                                                     active_qmask=m["mask"], max_iterations=50)
        return np.asarray(q)[m["arms"][GRIP_ARM]]

    handle_R = quat2mat(handle.q)
    return dict(bucket=np.asarray(body.p, float), bucket_vel=u.bucket.root_linear_velocity[0].cpu().numpy(),
                bucket_x=quat2mat(body.q)[:, 0], grip=np.asarray(handle.p, float) + handle_R @ grip_local(spec),
                grip_height=float(spec.pivot_z + grip_local(spec)[2]), rim=float(spec.rim_radius),
                points=np.concatenate(points), platform=np.asarray(u.platform.pose.p[0].cpu().numpy(), float),
                platform_corners=platform_corners(env), platform_outline=platform_outline(env),
                platform_top=float(u.platform.pose.p[0, 2]) + 2 * PLATFORM_HALF[2], platform_half=PLATFORM_HALF[0],
                base=u.agent.base_pose()[0].cpu().numpy().astype(float),
                base_vel=u.agent.robot.get_qvel()[0, :2].cpu().numpy().astype(float), tcp_p=np.asarray(tcp.p, float),
                tcp_R=quat2mat(tcp.q), arms={side: qpos[idx] for side, idx in m["arms"].items()},
                finger=float(qpos[m["fingers"][GRIP_ARM]]), torso=float(qpos[m["torso"]]), ik=ik)


def _gap(points: np.ndarray, base: np.ndarray, h: np.ndarray, hp: np.ndarray, width: float) -> float:
    """How far the nearest of ``points`` (xy) ahead of the base lies beyond its front face, within
    ``width`` of its axis (1 m where none does)."""
    rel = points[:, :2] - base[:2]
    ahead, side = rel @ h, rel @ hp
    band = (np.abs(side) < width) & (ahead > 0)
    return float(ahead[band].min()) - BASE_HALF if band.any() else 1.0


def _platform(s: dict, h: np.ndarray, hp: np.ndarray) -> dict:
    """Where the bucket is against the platform: the offset to its centre (from the tool once held:
    the bucket swings under it, the tool does not), the base's gap to it and whether it blocks the
    base, and whether the bucket is over it (at its centre, or the base stopped by it with the bucket
    well inside its edge, or already lowered near its top inside the edge: else the lowered bucket,
    drifting past OVER_TOL, is lifted again and the tool bounces between the two goals)."""
    tcp, top = s["tcp_p"], s["platform_top"]
    bottom = float(s["bucket"][2])  # the bucket's origin is its bottom's underside
    to_centre = s["platform"][:2] - (tcp[:2] if EMPTY_Q < s["finger"] < CLOSED_Q else s["bucket"][:2])
    gap = _gap(s["platform_outline"], s["base"], h, hp, BASE_WIDTH + SIDE_MARGIN)
    blocked = gap < FACE_CLEARANCE + 0.01
    c = s["platform_corners"]  # the bucket's centre inside the platform's edge, in the platform's frame
    ex, ey = (c[4] - c[0])[:2], (c[2] - c[0])[:2]
    local = np.array([to_centre @ ex / np.linalg.norm(ex), to_centre @ ey / np.linalg.norm(ey)])
    inside = s["platform_half"] - float(np.abs(local).max())
    over = (float(np.linalg.norm(to_centre)) < OVER_TOL or (blocked and inside > s["rim"] + SET_TOL)
            or (bottom < top + LIFT_MARGIN / 2 and inside > s["rim"]))
    return dict(to_centre=to_centre, gap=gap, blocked=blocked, over=over, lifted=bottom > top + 0.01)


def _carry(s: dict, p: dict, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Holding the bar: the tool's goal (lifted, or set down over the platform) and the base's velocity."""
    tcp, top = s["tcp_p"], s["platform_top"]
    v_world = np.zeros(2)
    if p["over"]:  # set it down: the tool to where the bottom rests on the platform
        return np.array([tcp[0], tcp[1], top + s["grip_height"] - GRASP_DEPTH - 0.02]), v_world
    goal = np.array([tcp[0], tcp[1], top + LIFT_MARGIN + s["grip_height"] - GRASP_DEPTH])
    if p["lifted"] and p["blocked"]:  # the base can go no nearer: reach on
        goal[:2] += p["to_centre"]
    if p["lifted"]:  # clear of the platform: carry
        v_world = CARRY_GAIN * p["to_centre"]
        sp = float(np.linalg.norm(v_world))
        if sp > MAX_CARRY:
            v_world *= MAX_CARRY / sp
        # change the base's velocity by at most CARRY_DV a step: a hanging bucket swings
        dv = v_world - s["base_vel"]
        n = float(np.linalg.norm(dv))
        if n > CARRY_DV:
            v_world = s["base_vel"] + dv * (CARRY_DV / n)
        fwd, fwd_cap = float(v_world @ h), BASE_GAIN * (p["gap"] - FACE_CLEARANCE)
        if fwd > fwd_cap:
            v_world = v_world + (fwd_cap - fwd) * h
    return goal, v_world


def _reach(s: dict, closing: np.ndarray, along_axis: np.ndarray, bx: np.ndarray, h: np.ndarray, hp: np.ndarray):
    """Not holding yet: the tool's goal (above the grip until lined up across the bar, then onto
    it), the gripper, the base's velocity toward its reach pose and its turn to face the bucket's x-axis."""
    base, grasp = s["base"], s["grip"] - np.array([0.0, 0.0, GRASP_DEPTH])
    err = grasp - s["tcp_p"]
    # errors across the bar (the fingers' closing axis), along it and up
    across, along = abs(float(err @ closing)), abs(float(err @ along_axis))
    gripper = 1.0
    if across < GRASP_TOL and along < ALONG_TOL and abs(float(err[2])) < GRASP_TOL:
        goal, gripper = grasp, -1.0
    else:
        misalign = max(across / ALIGN_TOL, along / (2 * ALONG_TOL))
        goal = grasp + np.array([0.0, 0.0, PREGRASP_UP * float(np.clip(misalign - 0.5, 0.0, 1.0))])
    e = s["grip"][:2] - REACH_AHEAD * h - REACH_SIDE * hp - base[:2]
    bgap = _gap(s["points"], base, h, hp, BASE_WIDTH + SIDE_MARGIN)
    fwd = min(BASE_GAIN * float(e @ h), BASE_GAIN * (bgap - FACE_CLEARANCE - LATERAL_BACKOFF * abs(float(e @ hp))))
    v_world = (np.clip(fwd, -MAX_APPROACH, MAX_APPROACH) * h
               + np.clip(BASE_GAIN * float(e @ hp), -MAX_APPROACH, MAX_APPROACH) * hp)
    heading = bx[:2] if bx[:2] @ h >= 0 else -bx[:2]
    turn = YAW_GAIN * wrap_angle(float(np.arctan2(heading[1], heading[0])) - base[2])
    return goal, gripper, v_world, turn


def expert_action(s: dict) -> np.ndarray:
    """The expert's ``pd_joint_delta_pos`` action (20,) for one state read by :func:`read_state`."""
    a, h, hp = start_action(s, TORSO_LIFT)
    bx = np.array([s["bucket_x"][0], s["bucket_x"][1], 0.0])
    bx /= max(np.linalg.norm(bx), 1e-6)
    closing = bx if bx @ s["tcp_R"][:, 1] >= 0 else -bx
    approach = np.array([0.0, 0.0, -1.0])
    goal_R = np.stack([np.cross(closing, approach), closing, approach], axis=1)
    tcp = s["tcp_p"]
    holding = EMPTY_Q < s["finger"] < CLOSED_Q  # closed on something at the grip: the bar
    if holding:
        (goal, v_world), gripper, turn = _carry(s, _platform(s, h, hp), h), -1.0, 0.0
    else:
        goal, gripper, v_world, turn = _reach(s, closing, goal_R[:, 0], bx, h, hp)
    step = goal - tcp
    if tcp[2] < goal[2] - 0.03 and not holding:  # below the goal: rise first
        step[:2] *= 0.3
    n = float(np.linalg.norm(step))
    q_goal = s["ik"](tcp + step * min(1.0, TOOL_STEP / max(n, 1e-9)), goal_R)
    a[ARMS[GRIP_ARM]] = np.clip((q_goal - s["arms"][GRIP_ARM]) / ARM_STEP, -1, 1)
    a[GRIPPER[GRIP_ARM]] = gripper
    a[BASE] = [float(np.clip(v_world @ h, -1, 1)), float(np.clip(v_world @ hp, -1, 1)),
               float(np.clip(turn / YAW_SCALE, -1, 1))]
    return a


def solve_move_bucket(env, seed=None, max_steps: int | None = None):
    """Reset with ``seed`` and drive the bucket expert (the chair expert's loop, :func:`drive_until_success`)."""
    return drive_until_success(env, seed, max_steps, lambda e: expert_action(read_state(e)), "bucket")
