"""Which object an episode of a procedural task runs: drawn from the episode seed, or named.

Balanced evaluation (:func:`bagbc.evaluate.episodes.balanced_objects`) names the object of every episode by its index
in the split (``reset(options={OBJECT_OPTION: k})``); the draw is still made, so that the rest of
the episode's start (target part, pose jitter) comes from the episode seed exactly as without it.
"""

from __future__ import annotations

import numpy as np

#: The reset option that names an episode's object by its index in the env's object list.
OBJECT_OPTION = "bagbc_object_index"


def episode_objects(rng, ids: tuple[int, ...], options: dict | None) -> np.ndarray:
    """One object id per parallel env: ``rng``'s draw, or ``ids[k mod len(ids)]`` where the reset
    options name index k."""
    drawn = np.asarray(rng.choice(np.array(ids)))
    k = (options or {}).get(OBJECT_OPTION)
    if k is None:
        return drawn
    return np.full_like(drawn, ids[int(k) % len(ids)])
