"""Reading ManiSkill3 trajectory files (.h5 + .json), whoever made them, with clear errors."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bagbc.errors import UserError


@dataclass
class RawEpisode:
    episode_id: int
    seed: int | list | None
    reset_kwargs: dict
    control_mode: str
    actions: np.ndarray
    env_states: dict | None
    success: bool


def _read_group(g) -> dict:
    out = {}
    for k, v in g.items():
        out[k] = _read_group(v) if hasattr(v, "keys") else v[()]
    return out


def _first_len(d: dict) -> int:
    for v in d.values():
        return _first_len(v) if isinstance(v, dict) else len(v)
    return 0


class RawTrajectory:
    """A validated pair of ManiSkill3 trajectory files."""

    def __init__(self, h5_path: Path):
        import h5py

        h5_path = Path(h5_path)
        if not h5_path.exists():
            raise UserError(f"{h5_path} does not exist")
        json_path = h5_path.with_suffix(".json")
        if not json_path.exists():
            raise UserError(f"no {json_path.name} beside {h5_path} (ManiSkill3 trajectories come as .h5 + .json)")
        try:
            meta = json.loads(json_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise UserError(f"{json_path} is not valid JSON ({e})") from None
        if not isinstance(meta, dict) or "env_info" not in meta or "episodes" not in meta:
            raise UserError(f"{json_path} is not a ManiSkill3 trajectory index (needs 'env_info' and 'episodes')")
        try:
            self.h5 = h5py.File(h5_path, "r")
        except OSError as e:
            raise UserError(f"{h5_path} is not a readable HDF5 file (truncated or corrupt?): {e}") from None
        self.path = h5_path
        self.json_path = json_path
        self.meta = meta
        info = meta["env_info"]
        self.env_id: str = info.get("env_id", "")
        if not self.env_id:
            raise UserError(f"{json_path}: env_info has no env_id")
        self.env_kwargs: dict = dict(info.get("env_kwargs") or {})
        self.max_episode_steps = info.get("max_episode_steps")
        self.episodes: list[dict] = list(meta["episodes"])
        self._check_matches()

    def _check_matches(self) -> None:
        for ep in self.episodes:
            key = f"traj_{ep['episode_id']}"
            try:
                if key not in self.h5:
                    raise UserError(f"{self.json_path.name} lists {key}, which {self.path.name} lacks: the .json does not match its .h5")
                n = self.h5[key]["actions"].shape[0]
            except (OSError, KeyError) as e:
                if isinstance(e, UserError):
                    raise
                raise UserError(f"{self.path} is truncated or corrupt (reading {key}: {e})") from None
            if "elapsed_steps" in ep and int(ep["elapsed_steps"]) != n:
                raise UserError(
                    f"{key}: the .json says {ep['elapsed_steps']} steps, the .h5 holds {n} actions: "
                    "the .json does not match its .h5"
                )

    def control_modes(self) -> set[str]:
        modes = {ep.get("control_mode") for ep in self.episodes}
        return {m for m in modes if m} or {self.env_kwargs.get("control_mode", "pd_joint_pos")}

    def successful(self) -> list[dict]:
        out = []
        for ep in self.episodes:
            ok = ep.get("success")
            if ok is None:
                g = self.h5[f"traj_{ep['episode_id']}"]
                ok = bool(g["success"][-1]) if "success" in g and len(g["success"]) else False
            if ok:
                out.append(ep)
        return out

    def load(self, ep: dict) -> RawEpisode:
        key = f"traj_{ep['episode_id']}"
        try:
            g = self.h5[key]
            actions = np.asarray(g["actions"][()], dtype=np.float32)
            states = _read_group(g["env_states"]) if "env_states" in g else None
        except OSError as e:
            raise UserError(f"{self.path} is truncated or corrupt (reading {key}: {e})") from None
        if states is not None and _first_len(states) != len(actions) + 1:
            raise UserError(
                f"{key}: {_first_len(states)} env states for {len(actions)} actions (expected one more): "
                "the file is inconsistent"
            )
        reset_kwargs = dict(ep.get("reset_kwargs") or {})
        seed = reset_kwargs.get("seed", ep.get("episode_seed"))
        if isinstance(seed, list) and len(seed) == 1:
            seed = seed[0]
        reset_kwargs["seed"] = seed
        return RawEpisode(
            episode_id=int(ep["episode_id"]),
            seed=seed,
            reset_kwargs=reset_kwargs,
            control_mode=ep.get("control_mode") or self.env_kwargs.get("control_mode", "pd_joint_pos"),
            actions=actions,
            env_states=states,
            success=bool(ep.get("success", True)),
        )

    def close(self) -> None:
        self.h5.close()
