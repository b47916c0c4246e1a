"""Per-member bootstrap index streams for bagging (the ensemble paper §2.4).

Member m draws its own resample of the N training frames (N draws with replacement, about
63.2% of them unique) and walks through it in a fresh random order each epoch. The batch at a
given step is a pure function of (seed, member, step), so a resumed run draws exactly what an
uninterrupted one would.
"""

from __future__ import annotations

import numpy as np

from bagbc.streams import bootstrap_rng, epoch_order_rng


class BootstrapSampler:
    def __init__(self, frames: np.ndarray, members: int, seed: int, bootstrap: bool = True, member_offset: int = 0):
        frames = np.asarray(frames, dtype=np.int64)
        if frames.size == 0:
            raise ValueError("BootstrapSampler needs at least one frame")
        self.members = members
        self.seed = seed
        self.bootstrap = bootstrap
        self.member_offset = member_offset  # streams depend on each member's index in the whole ensemble
        N = len(frames)
        # int32 halves the resident index arrays (20 members x 1.5M frames: 120 MB, not 240)
        itype = np.int32 if frames.max(initial=0) < 2**31 - 1 and N < 2**31 - 1 else np.int64
        frames = frames.astype(itype)
        self.frames = frames
        self.resamples = []
        for m in range(members):
            if bootstrap:
                rng = bootstrap_rng(seed, member_offset + m)
                self.resamples.append(frames[rng.integers(0, N, N)])
            else:
                self.resamples.append(frames)
        self._perm_cache: dict[tuple[int, int], np.ndarray] = {}

    def _perm(self, m: int, epoch: int) -> np.ndarray:
        key = (m, epoch)
        if key not in self._perm_cache:
            if len(self._perm_cache) > 4 * self.members:
                self._perm_cache.clear()
            rng = epoch_order_rng(self.seed, self.member_offset + m, epoch)
            self._perm_cache[key] = rng.permutation(len(self.frames)).astype(self.frames.dtype)
        return self._perm_cache[key]

    def member_indices(self, m: int, step: int, batch_size: int) -> np.ndarray:
        N = len(self.frames)
        start = step * batch_size
        pos = np.arange(start, start + batch_size)
        epochs, offs = pos // N, pos % N
        out = np.empty(batch_size, dtype=np.int64)
        for e in np.unique(epochs):
            sel = epochs == e
            out[sel] = self.resamples[m][self._perm(m, int(e))[offs[sel]]]
        return out

    def indices(self, step: int, batch_size: int) -> np.ndarray:
        """(members, batch_size) frame indices for training step ``step``."""
        return np.stack([self.member_indices(m, step, batch_size) for m in range(self.members)])

    def unique_fraction(self, m: int) -> float:
        return len(np.unique(self.resamples[m])) / len(self.frames)
