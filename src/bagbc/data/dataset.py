"""Reading a bagbc dataset: random access, its points held decompressed in memory when they fit."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from bagbc.errors import UserError
from bagbc.files import read_object


#: The largest decompressed point arrays (bytes) a Dataset holds in memory; above it each frame's
#: points are decompressed when read. Decompressing a batch's frames one by one costs a training
#: step about a third of its time on two cores (docs/results/speed.md, train_recipe).
IN_MEMORY_BYTES = 2 * 2**30


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def _cache_dir() -> Path:
    """Where verifications are remembered: $XDG_CACHE_HOME/bagbc/verified (~/.cache/bagbc/verified)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "bagbc" / "verified"


def _cache_key(data: Path, content_hash: str) -> str:
    import hashlib

    st = data.stat()
    stats = data.parent / "stats.json"
    stats_hash = hashlib.sha256(stats.read_bytes()).hexdigest() if stats.exists() else ""
    ident = f"{data.resolve()}|{st.st_size}|{st.st_mtime_ns}|{content_hash}|{stats_hash}"
    return hashlib.sha256(ident.encode()).hexdigest()[:32]


class Dataset:
    """A converted dataset of point clouds or of ManiSkill3 states (``obs_mode``; see
    :mod:`bagbc.data.format` for the layout).

    ``read(indices)`` returns a dict of numpy arrays for those frames: the observation's arrays
    (``obs_keys``), the action, episode, t and object. The file is opened lazily
    in each process (h5py handles do not survive a fork), the per-frame state/action arrays are
    memory-mapped, and the points are decompressed once, at the first read, when they fit in
    ``IN_MEMORY_BYTES`` (``in_memory``: True or False to decide instead); otherwise each frame's
    points decompress on their own when read.
    """

    def __init__(self, path: str | Path, verify: bool = True, in_memory: bool | None = None):
        from bagbc.data.format import FORMAT

        self.path = Path(path)
        mpath = self.path / "manifest.json"
        if not (self.path / "data.h5").exists() or not mpath.exists():
            partial = list(self.path.parent.glob(self.path.name + ".partial-*")) if self.path.parent.exists() else []
            hint = " (only an unfinished conversion is there)" if partial else ""
            raise UserError(f"{self.path} is not a bagbc dataset: it needs data.h5 and manifest.json{hint}")
        fix = "the dataset is damaged: convert it again"
        self.manifest = read_object(mpath, fix)
        self.stats = read_object(self.path / "stats.json", fix)
        if self.manifest.get("format") != FORMAT:
            raise UserError(f"{self.path} is not a bagbc dataset (format {self.manifest.get('format')!r})")
        self._pid = None
        self._f = None
        self._mm: dict[str, np.ndarray] = {}
        self._points: dict[str, np.ndarray] | None = None
        self._in_memory = in_memory
        try:
            f = self._file()
            ep = f["episodes"]
            self.episode_start = ep["start"][()]
            self.episode_length = ep["length"][()]
            self.episode_seed = ep["seed"][()]
            self.episode_object = ep["object"][()]
        except (OSError, KeyError, ValueError) as e:
            raise UserError(f"{self.path / 'data.h5'} is unreadable (truncated or corrupt?): {_first_line(e)}") from None
        self._check_shapes()
        if verify:
            self.verify()

    def _check_shapes(self) -> None:
        """Every per-frame array has one row per frame, every episode lies inside them."""
        from bagbc.data.format import FRAME_KEYS, point_keys

        if self.num_frames < 1:
            raise UserError(f"{self.path} holds no frames (0 episodes): there is nothing to train on or to "
                            "inspect; convert it again from demonstrations")
        frames = self._f["frames"]
        for k in (*point_keys(self.obs_mode), *FRAME_KEYS):
            if k not in frames:
                raise UserError(f"{self.path}: data.h5 lacks frames/{k}; the dataset is damaged, convert it again")
            if frames[k].shape[0] != self.num_frames:
                raise UserError(f"{self.path}: frames/{k} has {frames[k].shape[0]} rows but the manifest says "
                                f"{self.num_frames} frames; the dataset is damaged, convert it again")
        n_ep = len(self.episode_start)
        if n_ep != self.num_episodes or (n_ep and (self.episode_start + self.episode_length).max() > self.num_frames):
            raise UserError(f"{self.path}: its episode table does not match its {self.num_frames} frames; "
                            "the dataset is damaged, convert it again")

    def verify(self, force: bool = False, quiet: bool = False) -> float:
        """Check the manifest's content hash against the arrays (once per version of data.h5: a
        verification is remembered by path, size and mtime in the user's cache folder); ``force``
        ignores that memory. Returns the seconds it took (0 when remembered)."""
        import time

        from bagbc.data.format import content_hash

        want = self.manifest.get("content_hash")
        if not want:
            return 0.0
        key = _cache_key(self.path / "data.h5", want)
        mark = _cache_dir() / key
        if not force and mark.exists():
            return 0.0
        size = (self.path / "data.h5").stat().st_size
        if not quiet and size > 50e6:
            import sys

            print(f"bagbc: verifying {self.path} ({size / 1e6:.0f} MB, once per version of the file)", file=sys.stderr)
        t0 = time.perf_counter()
        try:
            got = content_hash(self.path, obs_mode=self.obs_mode)
        except (OSError, KeyError, ValueError) as e:
            raise UserError(f"{self.path / 'data.h5'} is corrupt (reading it failed: {_first_line(e)}); "
                            "convert the dataset again") from None
        if got != want:
            raise UserError(f"{self.path}: its arrays do not match the manifest's content hash (changed or corrupt "
                            "after conversion); convert it again")
        from bagbc.data.format import stats_mismatch

        bad = stats_mismatch(self.stats, {k: self.frames(k) for k in ("state", "action")})
        if bad:
            raise UserError(f"{self.path}/stats.json does not match the dataset's arrays ({bad}): it was changed "
                            "after conversion; convert the dataset again")
        try:
            mark.parent.mkdir(parents=True, exist_ok=True)
            tmp = mark.with_name(f".{key}.{os.getpid()}")
            tmp.write_text(f"{(self.path / 'data.h5').resolve()}\n")
            os.replace(tmp, mark)
        except OSError:
            pass  # no cache folder to write: verify again next time
        return time.perf_counter() - t0

    def action_bounds_warning(self) -> str | None:
        """A warning when recorded actions leave the env's action bounds (the policy's tanh head
        cannot reach them: a corrupt or foreign dataset)."""
        lo, hi = self.manifest.get("action_low"), self.manifest.get("action_high")
        if not lo or not hi or not self.num_frames:
            return None
        actions = np.asarray(self.frames("action"))  # the arrays themselves, not what stats.json says
        lo, hi, amin, amax = map(np.asarray, (lo, hi, actions.min(0), actions.max(0)))
        tol = 1e-4 * np.maximum(1.0, hi - lo)
        bad = np.nonzero((amin < lo - tol) | (amax > hi + tol))[0]
        if not len(bad):
            return None
        d = int(bad[0])
        return (f"{self.path}: actions leave the env's action bounds in {len(bad)} dimension(s), e.g. a[{d}] spans "
                f"[{amin[d]:g}, {amax[d]:g}] outside [{lo[d]:g}, {hi[d]:g}]")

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
        """Points per frame (0: a dataset of ManiSkill3 states)."""
        return int(self.manifest["obs"]["points"]) if self.obs_mode == "pointcloud" else 0

    @property
    def obs(self):
        """How the frames were observed (:class:`bagbc.sim.observe.ObsConfig`; older manifests get
        the defaults of settings added since, e.g. random sampling, point clouds)."""
        from bagbc.sim.observe import obs_config

        return obs_config(self.manifest["obs"])

    @property
    def obs_mode(self) -> str:
        """'pointcloud' or 'state' (ManiSkill3's state vector), as converted (``--obs.mode``)."""
        return self.obs.mode

    @property
    def obs_keys(self) -> tuple[str, ...]:
        """The observation arrays of a frame (:data:`bagbc.sim.observe.OBS_MODES`): what a model reads."""
        from bagbc.sim.observe import OBS_MODES

        return OBS_MODES[self.obs_mode]

    @property
    def state_dim(self) -> int:
        return int(sum(w for _, w in self.manifest["state_layout"]))

    @property
    def action_dim(self) -> int:
        return int(self.manifest["action_dim"])

    @property
    def group_names(self) -> list[str]:
        return list(self.manifest.get("group_names") or [])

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
            self._mm, self._points = {}, None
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

    @property
    def points_bytes(self) -> int:
        """The size of the decompressed point arrays."""
        from bagbc.data.format import point_keys

        frames = self._file()["frames"]
        return int(sum(frames[k].size * frames[k].dtype.itemsize for k in point_keys(self.obs_mode)))

    def _points_in_memory(self) -> dict[str, np.ndarray] | None:
        """The point arrays decompressed, read once per process, or None when they stay on disk."""
        from bagbc.data.format import point_keys

        f = self._file()
        if self._points is None and (self._in_memory if self._in_memory is not None
                                     else self.points_bytes <= IN_MEMORY_BYTES):
            try:
                self._points = {k: f["frames"][k][()] for k in point_keys(self.obs_mode)}
            except OSError as e:
                raise UserError(f"{self.path / 'data.h5'} is corrupt (its points cannot be read: "
                                f"{_first_line(e)}); convert the dataset again") from None
        return self._points

    def read(self, indices) -> dict[str, np.ndarray]:
        """Frames at ``indices`` (any order, repeats allowed), as a dict of numpy arrays."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self.num_frames):
            raise IndexError(f"frame index out of range [0, {self.num_frames})")
        from bagbc.data.format import point_keys

        f = self._file()
        out = {k: self._mm[k][idx] for k in ("state", "action", "episode", "t", "object")}
        held = self._points_in_memory()
        if held is not None:
            return {**out, **{k: v[idx] for k, v in held.items()}}
        uniq, inverse = np.unique(idx, return_inverse=True)
        for k in point_keys(self.obs_mode):
            ds = f["frames"][k]
            buf = np.empty((len(uniq), *ds.shape[1:]), dtype=ds.dtype)
            for j, i in enumerate(uniq):
                try:
                    ds.read_direct(buf, np.s_[i], np.s_[j])
                except OSError as e:
                    raise UserError(f"{self.path / 'data.h5'} is corrupt (frame {i} of frames/{k} cannot be read: "
                                    f"{_first_line(e)}); convert the dataset again") from None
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
