"""``bagbc convert --use-stored-obs``: frames from point clouds a trajectory file already holds.

ManiSkill3's replay tool (``python -m mani_skill.trajectory.replay_trajectory --traj-path F -o
pointcloud --save-traj --use-env-states``) writes each episode's observations beside its actions,
in ManiSkill3's RecordEpisode layout: ``traj_N/obs/{agent,extra}/KEY`` and
``traj_N/obs/pointcloud/{xyzw,rgb,segmentation}``, one entry more than there are actions (the
observation after the last action has none, and no frame is made of it). With ``--use-stored-obs``
conversion takes those clouds instead of rendering its own; the rest is conversion's usual path:
the same group spec and segmentation-id lookup, the same downsampling and random stream, the agent
state flattened in the layout the env gives.

The id -> entity table comes from an env reset at the episode's seed, as the replay tool reset its
env before it restored the first state: segmentation ids are given when the scene is built (which
a seed may choose, e.g. the object of a YCB task), and the entities a task picks per episode
(``@attr:`` masks, a cabinet's target handle) are picked by that reset. The recorded env states
cannot say either (they hold poses and velocities only), and are not needed: nothing is rendered.
That reset reproduces the replay's scene when the replay ran on the CPU, as this env does; a file
replayed on the GPU (``-b physx_cuda``, batched, with its own randomisation) is refused.

The tool renders with the stock meshes and ManiSkill3's lit shader, so the dataset records
``obs.render: full`` and ``obs.shading: lit`` and evaluation renders the same way; the camera is the file's. Control-mode conversion is refused: it replays new
states (with another number of steps), of which the file holds no observations.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from bagbc.errors import UserError
from bagbc.sim.observe import ObsConfig

#: How the manifest names the source of stored observations.
STORED_TOOL = "ManiSkill3 RecordEpisode obs (mani_skill.trajectory.replay_trajectory -o pointcloud --save-traj)"

#: The arrays of a stored point-cloud observation that a frame is made from.
CLOUD_KEYS = ("xyzw", "rgb", "segmentation")

#: The simulation backends whose episodes a CPU env reset at the same seed reproduces (ManiSkill3's names).
CPU_BACKENDS = ("cpu", "physx_cpu")

_HOW = "make one with ManiSkill3's replay tool (-o pointcloud --save-traj --use-env-states)"


def file_camera(raw, where: str) -> tuple[int, int] | None:
    """The camera the file's observations were rendered with: ``sensor_configs`` in its env kwargs
    (one width and height for every camera, what ``--obs.camera`` gives), None for the task's."""
    sc = raw.env_kwargs.get("sensor_configs")
    if not sc:
        return None
    if not isinstance(sc, dict) or set(sc) != {"width", "height"}:
        raise UserError(f"{where}: its env_kwargs set sensor_configs {sc}; --use-stored-obs reproduces one width and "
                        "height for every camera only (--obs.camera): convert without --use-stored-obs")
    return int(sc["width"]), int(sc["height"])


def stored_obs_config(raw, episodes: list[dict], obs: ObsConfig, target: str,
                      modes: set[str]) -> tuple[ObsConfig, dict]:
    """Check that ``raw`` holds stored point clouds that conversion to ``obs`` in ``target`` can use;
    return the observation settings the dataset records (full render, the file's camera) and
    the manifest's ``obs_source``. Reads nothing big."""
    where = str(raw.path)
    if obs.mode != "pointcloud":
        raise UserError(f"--use-stored-obs takes stored point clouds; --obs.mode {obs.mode} is made from the recorded "
                        "states: convert without --use-stored-obs")
    other = sorted(m for m in modes if m != target)
    if other:
        raise UserError(f"--use-stored-obs keeps the observations stored for the recorded {', '.join(other)} actions; "
                        f"converting them to {target} replays new states the file holds no observations of: convert "
                        f"without --use-stored-obs, or replay with ManiSkill3's tool in {target} (-c {target}) first")
    mode = raw.env_kwargs.get("obs_mode")
    g = raw.h5[f"traj_{episodes[0]['episode_id']}"]
    o = g.get("obs")
    has_obs = o is not None and (len(o) > 0 if hasattr(o, "keys") else int(np.prod(o.shape[1:])) > 0)
    if not has_obs or mode in (None, "none"):
        raise UserError(f"{where} holds no stored observations (actions and env states only): convert without "
                        f"--use-stored-obs (bagbc renders them), or {_HOW}")
    if mode != "pointcloud" or not hasattr(o, "keys") or "pointcloud" not in o:
        raise UserError(f"{where} stores observations in obs_mode {mode!r}, not point clouds: --use-stored-obs "
                        f"needs obs_mode 'pointcloud'; {_HOW}")
    backend = raw.env_kwargs.get("sim_backend", "physx_cpu")
    if backend not in CPU_BACKENDS:
        raise UserError(f"{where} was replayed on {backend}: --use-stored-obs rebuilds each episode's segmentation "
                        "table from a CPU env reset at its seed, which reproduces CPU replays only: replay with "
                        "-b physx_cpu, or convert without --use-stored-obs")
    camera = file_camera(raw, where)
    if obs.camera is not None and camera is not None and tuple(obs.camera) != camera:
        raise UserError(f"--obs.camera {obs.camera[0]}x{obs.camera[1]}: the stored observations were rendered at "
                        f"{camera[0]}x{camera[1]} (the file's sensor_configs); leave --obs.camera out")
    # the file's camera (None: the task's, which check_cameras compares a given --obs.camera with)
    effective = replace(obs, render="full", decimate_keep=ObsConfig.decimate_keep, camera=camera, shading="lit")
    source = {"stored": True, "tool": STORED_TOOL, "obs_mode": mode,
              "sim_backend": raw.env_kwargs.get("sim_backend"), "camera": list(camera) if camera else None}
    return effective, source


def check_cameras(cams: dict[str, list[int]], obs: ObsConfig, camera: tuple[int, int] | None) -> None:
    """``--obs.camera`` given for a file that records no camera: it must be the task's own."""
    if obs.camera is None or camera is not None:
        return
    want = [int(v) for v in obs.camera]
    other = {uid: wh for uid, wh in cams.items() if list(wh) != want}
    if other:
        got = ", ".join(f"{uid} {w}x{h}" for uid, (w, h) in other.items())
        raise UserError(f"--obs.camera {want[0]}x{want[1]}: the stored observations were rendered with the task's "
                        f"cameras ({got}); leave --obs.camera out")


def read_episode(raw, ep_id: int, n_actions: int, layout: list[tuple[str, int]]) -> dict:
    """An episode's stored observations as numpy arrays, one per action (the last one dropped):
    ``{"agent": {...}, "extra": {...}, "pointcloud": {xyzw, rgb, segmentation}}`` with the state
    keys of ``layout``."""
    key = f"traj_{ep_id}"
    try:
        o = raw.h5[key]["obs"]
        if not hasattr(o, "keys") or "pointcloud" not in o:
            raise UserError(f"{key} of {raw.path} stores no point clouds (its obs holds "
                            f"{', '.join(o) if hasattr(o, 'keys') else 'a flat array'}); {_HOW}")
        pc = o["pointcloud"]
        missing = [k for k in CLOUD_KEYS if k not in pc]
        if missing:
            raise UserError(f"{key} of {raw.path}: its stored point clouds lack {', '.join(missing)}; {_HOW}")
        n = pc["xyzw"].shape[0]
        if n != n_actions + 1:
            raise UserError(f"{key} of {raw.path}: {n} stored observations for {n_actions} actions (expected one "
                            "more): the file is inconsistent")
        out: dict = {"pointcloud": {k: pc[k][:n_actions] for k in CLOUD_KEYS}}
        for name, width in layout:
            top, k = name.split("/", 1)
            if top not in o or k not in o[top]:
                raise UserError(f"{key} of {raw.path} stores no {name}, which the agent state holds "
                                "(--obs.state-keys chooses others)")
            v = o[top][k][:n_actions]
            got = int(np.prod(v.shape[1:])) if v.ndim > 1 else 1
            if got != width:
                raise UserError(f"{key} of {raw.path}: stored {name} has {got} values a frame, the env's {width}: "
                                "the file was made with another robot or task version")
            out.setdefault(top, {})[k] = v
    except OSError as e:
        raise UserError(f"{raw.path} is truncated or corrupt (reading {key}/obs: {e})") from None
    return out


def check_scene(stored: dict, env_obs: dict, id_map: dict, ep_id: int, seed, path) -> None:
    """The stored clouds fit the env reset at the episode's seed: as many points a frame as its
    cameras give, and no segmentation id that its scene lacks."""
    n_env = int(torch.as_tensor(env_obs["pointcloud"]["xyzw"]).shape[1])
    n = stored["pointcloud"]["xyzw"].shape[1]
    if n != n_env:
        raise UserError(f"traj_{ep_id} of {path}: {n} stored points a frame, the env's cameras give {n_env}: "
                        "the file was rendered with other camera settings")
    ids = np.unique(stored["pointcloud"]["segmentation"])
    unknown = [int(i) for i in ids if i > 0 and int(i) not in id_map]
    if unknown:
        raise UserError(f"traj_{ep_id} of {path}: stored segmentation ids {unknown[:5]} are no entity of the scene at "
                        f"seed {seed}: the file was made from another scene")


def frame_obs(stored: dict, t: int) -> dict:
    """Frame ``t`` of :func:`read_episode`'s arrays as the batched (B=1) observation an env gives."""
    return {top: {k: torch.from_numpy(np.ascontiguousarray(v[t:t + 1])) for k, v in d.items()}
            for top, d in stored.items()}
