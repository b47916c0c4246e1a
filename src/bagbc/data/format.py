"""On-disk layout of a bagbc dataset (a folder) and the writer that makes one.

    DATASET/
      data.h5        frames/xyz   (N, P, 3) float32  one compressed chunk per frame
                     frames/rgb   (N, P, 3) uint8    one compressed chunk per frame
                     frames/group (N, P)    uint8    one compressed chunk per frame
                     frames/state (N, S) float32, frames/action (N, A) float32,
                     frames/episode, frames/t (N,) int32, frames/object (N,) int16  contiguous
                     episodes/start, length, seed, source_id, object (E,)
      stats.json     normalisation statistics (state, action) and group-size statistics
      manifest.json  what made it: sources, env, control mode, camera, budget, groups,
                     state layout, versions, and a content hash of every array

A dataset of ManiSkill3 state observations (``bagbc convert --obs.mode state``; the manifest's
"obs" is ``{"mode": "state"}``) has the same folder, episode table, statistics and content hash,
without the point arrays: its frames are frames/state (N, S), ManiSkill3's flat state vector
(its parts in the manifest's state_layout, S in its state_dim), and the action. Which arrays a
mode stores: :func:`point_keys` (from :data:`bagbc.sim.observe.OBS_MODES`).

Per-frame chunks make random access cheap (one frame decompresses on its own); the small
per-frame arrays are contiguous, so the reader memory-maps them. Nothing needs to be resident.
The writer works in ``DATASET.partial-*`` and renames it into place only when complete.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

from bagbc.sim.groups import PAD

FORMAT = "bagbc-dataset"
VERSION = 1
POINT_KEYS = ("xyz", "rgb", "group")
FRAME_KEYS = ("state", "action", "episode", "t", "object")


def point_keys(obs_mode: str) -> tuple[str, ...]:
    """The chunked per-frame arrays (points) a dataset of ``obs_mode`` stores: none for states."""
    from bagbc.sim.observe import OBS_MODES

    return tuple(k for k in OBS_MODES[obs_mode] if k in POINT_KEYS)


def hashed_keys(obs_mode: str) -> tuple[str, ...]:
    """The arrays the content hash covers, in its order: the observation's, then the action."""
    from bagbc.sim.observe import OBS_MODES

    return (*OBS_MODES[obs_mode], "action")
COMPRESSION = dict(compression="gzip", compression_opts=1, shuffle=True)


def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("bagbc", "mani-skill", "sapien", "torch", "numpy", "h5py", "fpsample"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def recorded_content_hash(data: Path) -> str | None:
    """The content hash a dataset folder's manifest.json records (None where it is unreadable)."""
    try:
        return json.loads((Path(data) / "manifest.json").read_text()).get("content_hash")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None


def content_hash(path: Path, on_bytes=None, obs_mode: str = "pointcloud") -> str:
    """Recompute a dataset's content hash (what the writer put in manifest.json): SHA-256 over,
    episode by episode, its xyz, rgb, group, state and action arrays (a state dataset: its state
    and action). Raises OSError or KeyError when the file cannot be read (corrupt chunks, missing
    arrays)."""
    import h5py

    h = hashlib.sha256()
    with h5py.File(Path(path) / "data.h5", "r") as f:
        fr, ep = f["frames"], f["episodes"]
        starts, lengths = ep["start"][()], ep["length"][()]
        small = {k: fr[k][()] for k in ("state", "action")}
        for a, n in zip(starts, lengths):
            for k in hashed_keys(obs_mode):
                arr = small[k][a:a + n] if k in small else fr[k][a:a + n]
                b = np.ascontiguousarray(arr).tobytes()
                h.update(b)
                if on_bytes is not None:
                    on_bytes(len(b))
    return h.hexdigest()


class _Moments:
    def __init__(self, dim: int):
        self.n = 0
        self.sum = np.zeros(dim)
        self.sumsq = np.zeros(dim)
        self.min = np.full(dim, np.inf)
        self.max = np.full(dim, -np.inf)

    def add(self, x: np.ndarray) -> None:
        x = x.astype(np.float64)
        self.n += len(x)
        self.sum += x.sum(0)
        self.sumsq += (x * x).sum(0)
        self.min = np.minimum(self.min, x.min(0))
        self.max = np.maximum(self.max, x.max(0))

    def to_dict(self) -> dict:
        mean = self.sum / max(self.n, 1)
        var = np.maximum(self.sumsq / max(self.n, 1) - mean**2, 0.0)
        return {"mean": mean.tolist(), "std": np.sqrt(var).tolist(), "min": self.min.tolist(), "max": self.max.tolist()}


def array_stats(x: np.ndarray) -> dict:
    """The statistics stats.json records for one per-frame array (mean, std, min, max per column)."""
    m = _Moments(x.shape[1] if x.ndim > 1 else 1)
    if len(x):
        m.add(x.reshape(len(x), -1))
    return m.to_dict()


def stats_mismatch(stats: dict, arrays: dict) -> str | None:
    """The first statistic of stats.json that the arrays do not give (None: they agree)."""
    for key, x in arrays.items():
        want, got = stats.get(key), array_stats(np.asarray(x))
        if not isinstance(want, dict):
            return f"{key}: missing"
        for s in ("mean", "std", "min", "max"):
            w = np.asarray(want.get(s, []), dtype=float)
            g = np.asarray(got[s], dtype=float)
            if w.shape != g.shape or not np.allclose(w, g, rtol=1e-4, atol=1e-5, equal_nan=True):
                return f"{key} {s}"
    return None


class DatasetWriter:
    """Appends whole episodes; ``finish(manifest)`` writes stats and manifest and renames.
    ``obs_mode``: the frames' (see :func:`point_keys`); a state dataset has no points (``points``
    and ``num_groups`` unused)."""

    def __init__(self, out: Path, points: int, state_dim: int, action_dim: int, num_groups: int,
                 obs_mode: str = "pointcloud"):
        import h5py

        self.out = Path(out)
        self.tmp = self.out.with_name(f"{self.out.name}.partial-{os.getpid()}-{int(time.time())}")
        self.tmp.mkdir(parents=True)
        self.f = h5py.File(self.tmp / "data.h5", "w")
        self.points, self.state_dim, self.action_dim, self.num_groups = points, state_dim, action_dim, num_groups
        self.obs_mode = obs_mode
        self.point_keys = point_keys(obs_mode)
        g = self.f.create_group("frames")
        shapes = {"xyz": ((points, 3), "f4"), "rgb": ((points, 3), "u1"), "group": ((points,), "u1")}
        self.ds = {
            k: g.create_dataset(k, shape=(0, *s), maxshape=(None, *s), dtype=dt, chunks=(1, *s), **COMPRESSION)
            for k, (s, dt) in shapes.items() if k in self.point_keys
        }
        self.small: dict[str, list[np.ndarray]] = {k: [] for k in FRAME_KEYS}
        self.episodes: dict[str, list] = {k: [] for k in ("start", "length", "seed", "source_id", "object")}
        self.n = 0
        self.hash = hashlib.sha256()
        self.state_m = _Moments(state_dim)
        self.action_m = _Moments(action_dim)
        self.group_counts = []

    def add_episode(self, frames: dict[str, np.ndarray], seed: int, source_id: int, object_id: int) -> None:
        T = len(frames["action"])
        for k in self.point_keys:
            ds = self.ds[k]
            ds.resize(self.n + T, axis=0)
            ds[self.n : self.n + T] = frames[k]
        e = len(self.episodes["start"])
        self.small["state"].append(frames["state"].astype(np.float32))
        self.small["action"].append(frames["action"].astype(np.float32))
        self.small["episode"].append(np.full(T, e, np.int32))
        self.small["t"].append(np.arange(T, dtype=np.int32))
        self.small["object"].append(np.full(T, object_id, np.int16))
        for k in hashed_keys(self.obs_mode):
            self.hash.update(np.ascontiguousarray(frames[k]).tobytes())
        self.state_m.add(frames["state"])
        self.action_m.add(frames["action"])
        if "group" in self.point_keys:
            g = frames["group"].astype(np.int64)
            counts = np.stack([(g == c).sum(1) for c in range(self.num_groups + 1)] + [(g == PAD).sum(1)], 1)
            self.group_counts.append(counts)
        self.episodes["start"].append(self.n)
        self.episodes["length"].append(T)
        self.episodes["seed"].append(int(seed) if seed is not None else -1)
        self.episodes["source_id"].append(source_id)
        self.episodes["object"].append(object_id)
        self.n += T

    def finish(self, manifest: dict, group_names: list[str]) -> Path:
        g = self.f["frames"]
        dtypes = {"state": np.float32, "action": np.float32, "episode": np.int32, "t": np.int32, "object": np.int16}
        for k in FRAME_KEYS:
            arr = np.concatenate(self.small[k]) if self.small[k] else np.zeros((0,), dtypes[k])
            g.create_dataset(k, data=arr.astype(dtypes[k]))  # contiguous: memory-mappable
        eg = self.f.create_group("episodes")
        for k, v in self.episodes.items():
            eg.create_dataset(k, data=np.asarray(v, dtype=np.int64))
        self.f.attrs["format"] = FORMAT
        self.f.attrs["version"] = VERSION
        self.f.close()
        stats = {"state": self.state_m.to_dict(), "action": self.action_m.to_dict()}
        if self.group_counts:  # point clouds: how many points each group has per frame
            counts = np.concatenate(self.group_counts)
            names = list(group_names) + ["background", "padding"]
            stats["group_points"] = {
                n: {"mean": float(counts[:, i].mean()), "min": int(counts[:, i].min()), "max": int(counts[:, i].max()),
                    "frames_empty": float((counts[:, i] == 0).mean())}
                for i, n in enumerate(names)
            }
        (self.tmp / "stats.json").write_text(json.dumps(stats, indent=1))
        manifest = dict(manifest)
        manifest.update(
            format=FORMAT, version=VERSION, num_frames=self.n, num_episodes=len(self.episodes["start"]),
            content_hash=self.hash.hexdigest(), package_versions=package_versions(),
            created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        )
        (self.tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
        if self.out.exists():
            shutil.rmtree(self.out)
        os.replace(self.tmp, self.out)
        return self.out

    def abort(self) -> None:
        try:
            self.f.close()
        except Exception:
            pass
        shutil.rmtree(self.tmp, ignore_errors=True)
