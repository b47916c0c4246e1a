"""Reading a bagbc dataset: random access without loading it into memory."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from bagbc.errors import UserError


class Dataset:
    """A converted point-cloud dataset (see :mod:`bagbc.data.format` for the layout).

    ``read(indices)`` returns a dict of numpy arrays for those frames. The file is opened lazily
    in each process (h5py handles do not survive a fork), the per-frame state/action arrays are
    memory-mapped, and each frame's points decompress on their own.
    """

    def __init__(self, path: str | Path):
        from bagbc.data.format import FORMAT

        self.path = Path(path)
        mpath = self.path / "manifest.json"
        if not (self.path / "data.h5").exists() or not mpath.exists():
            partial = list(self.path.parent.glob(self.path.name + ".partial-*")) if self.path.parent.exists() else []
            hint = " (only an unfinished conversion is there)" if partial else ""
            raise UserError(f"{self.path} is not a bagbc dataset: it needs data.h5 and manifest.json{hint}")
        try:
            self.manifest = json.loads(mpath.read_text())
            self.stats = json.loads((self.path / "stats.json").read_text())
        except (json.JSONDecodeError, FileNotFoundError) as e:
            raise UserError(f"{self.path}: unreadable manifest or stats ({e})") from None
        if self.manifest.get("format") != FORMAT:
            raise UserError(f"{self.path} is not a bagbc dataset (format {self.manifest.get('format')!r})")
        self._pid = None
        self._f = None
        self._mm: dict[str, np.ndarray] = {}
        f = self._file()
        ep = f["episodes"]
        self.episode_start = ep["start"][()]
        self.episode_length = ep["length"][()]
        self.episode_seed = ep["seed"][()]
        self.episode_object = ep["object"][()]

    # -- metadata -----------------------------------------------------------------------------
    @property
    def env_id(self) -> str:
        return self.manifest["env_id"]

    @property
    def task(self) -> str:
        return self.manifest.get("task", self.env_id)

    @property
    def num_frames(self) -> int:
        return int(self.manifest["num_frames"])

    @property
    def num_episodes(self) -> int:
        return int(self.manifest["num_episodes"])

    @property
    def points(self) -> int:
        return int(self.manifest["obs"]["points"])

    @property
    def state_dim(self) -> int:
        return int(sum(w for _, w in self.manifest["state_layout"]))

    @property
    def action_dim(self) -> int:
        return int(self.manifest["action_dim"])

    @property
    def group_names(self) -> list[str]:
        return list(self.manifest["group_names"])

    @property
    def num_groups(self) -> int:
        return len(self.group_names)

    def __len__(self) -> int:
        return self.num_frames

    # -- access -------------------------------------------------------------------------------
    def _file(self):
        import h5py

        if self._f is None or self._pid != os.getpid():
            self._f = h5py.File(self.path / "data.h5", "r")
            self._pid = os.getpid()
            self._mm = {}
            for k in ("state", "action", "episode", "t", "object"):
                ds = self._f["frames"][k]
                offset = ds.id.get_offset()
                if offset is None or ds.size == 0:  # empty or not contiguous: read it
                    self._mm[k] = ds[()]
                else:
                    self._mm[k] = np.memmap(self.path / "data.h5", mode="r", dtype=ds.dtype, offset=offset, shape=ds.shape)
        return self._f

    def frames(self, key: str) -> np.ndarray:
        """A per-frame array (state, action, episode, t, object), memory-mapped."""
        self._file()
        return self._mm[key]

    def read(self, indices) -> dict[str, np.ndarray]:
        """Frames at ``indices`` (any order, repeats allowed), as a dict of numpy arrays."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self.num_frames):
            raise IndexError(f"frame index out of range [0, {self.num_frames})")
        f = self._file()
        out = {k: self._mm[k][idx] for k in ("state", "action", "episode", "t", "object")}
        uniq, inverse = np.unique(idx, return_inverse=True)
        for k in ("xyz", "rgb", "group"):
            ds = f["frames"][k]
            buf = np.empty((len(uniq), *ds.shape[1:]), dtype=ds.dtype)
            for j, i in enumerate(uniq):
                ds.read_direct(buf, np.s_[i], np.s_[j])
            out[k] = buf[inverse]
        return out

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in self.read([i]).items()}

    # -- splits -------------------------------------------------------------------------------
    def episode_frames(self, episodes) -> np.ndarray:
        """All frame indices of the given episode numbers, in order."""
        eps = np.asarray(episodes, dtype=np.int64).reshape(-1)
        if eps.size == 0:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate([np.arange(self.episode_start[e], self.episode_start[e] + self.episode_length[e]) for e in eps])

    def split(self, val_fraction: float = 0.1, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Episode-level split: (train frame indices, validation frame indices).

        Whole episodes go to one side, chosen by a seeded permutation; with one episode there is
        no validation set.
        """
        if not 0.0 <= val_fraction < 1.0:
            raise UserError("val_fraction must be in [0, 1)")
        E = self.num_episodes
        n_val = int(round(E * val_fraction)) if E > 1 else 0
        n_val = min(n_val, E - 1)
        perm = np.random.default_rng(seed).permutation(E)
        val = np.sort(perm[:n_val])
        train = np.sort(perm[n_val:])
        return self.episode_frames(train), self.episode_frames(val)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
            self._mm = {}
