"""Every random stream bagbc draws from, named by purpose, in one place.

Each stream is a pure function of the numbers that identify it (run seed, member, step, ...)
plus a fixed salt, so a member draws alike alone or stacked with others, on one machine or on a
Ray worker, and a resumed run draws exactly what an uninterrupted one would. The salts below
are part of the benchmark: cabinet geometry, the demo's figures and every README table depend on
them. Changing one changes the numbers drawn; tests/test_streams.py pins a few.

numpy and torch are imported where a stream is made, so importing this module stays light.
"""

from __future__ import annotations

#: Salt of each member's bootstrap resample (seed, member).
BOOTSTRAP_SALT = 0xB007
#: Salt of each member's per-epoch walk through its resample (seed, member, epoch).
EPOCH_ORDER_SALT = 0x5EED
#: Salt of each member's feature-diversity basis (seed, member).
DIVERSITY_BASIS_SALT = 0xD1CE
#: Salt of each member's augmentation at each training step (seed, step, member).
AUGMENTATION_SALT = 0xA06
#: Salt of a procedural cabinet's geometry (cabinet id, kind).
CABINET_SALT = 0xCAB
#: Salt of a procedural swivel chair's geometry and physics (chair id).
CHAIR_SALT = 0xC4A1
#: Salt of a procedural bucket's geometry and physics (bucket id).
BUCKET_SALT = 0xB0C7
#: Salt of the executed-action noise of one collected episode (episode seed).
ACTION_NOISE_SALT = 0xDA27
#: Evaluation's point sampling: the episode seed plus this offset (apart from the env's own seed).
EVAL_SAMPLING_OFFSET = 7919
#: Initialisation: member j of run seed s draws from torch seed ``s * stride + j``.
INIT_SEED_STRIDE = 100_003
#: Dropout seeds are folded into a non-negative int64.
_INT63 = 0x7FFF_FFFF_FFFF_FFFF


def init_generators(seed: int, members: int, offset: int = 0) -> list:
    """Initialisation of members ``offset .. offset + members - 1`` (one torch generator each)."""
    import torch

    return [torch.Generator().manual_seed(int(seed) * INIT_SEED_STRIDE + offset + j) for j in range(members)]


def bootstrap_rng(seed: int, member: int):
    """Member ``member``'s bootstrap resample of the training frames."""
    import numpy as np

    return np.random.default_rng([seed, member, BOOTSTRAP_SALT])


def epoch_order_rng(seed: int, member: int, epoch: int):
    """The order in which member ``member`` walks its resample in epoch ``epoch``."""
    import numpy as np

    return np.random.default_rng([seed, member, epoch, EPOCH_ORDER_SALT])


def diversity_basis_rng(seed: int, member: int):
    """The random symmetric matrix whose eigenvectors are member ``member``'s diversity basis."""
    import numpy as np

    return np.random.default_rng([seed, member, DIVERSITY_BASIS_SALT])


def augmentation_generator(seed: int, step: int, member: int = 0):
    """Augmentation randomness of one member at one training step (a torch generator)."""
    import numpy as np
    import torch

    state = np.random.SeedSequence([seed, step, member, AUGMENTATION_SALT]).generate_state(1)[0]
    return torch.Generator().manual_seed(int(state))


def dropout_seed(seed: int, member: int, step: int, call: int) -> int:
    """Seed of member ``member``'s dropout masks at training step ``step``, ``call``-th draw."""
    return hash((seed, member, step, call)) & _INT63


def conversion_sampling_generator(seed: int, episode_id: int):
    """Conversion's random point downsampling of one recorded episode (a torch generator)."""
    import numpy as np
    import torch

    return torch.Generator().manual_seed(int(np.random.SeedSequence([seed, episode_id]).generate_state(1)[0]))


def evaluation_sampling_seed(episode_seed: int) -> int:
    """Seed of evaluation's random point downsampling in the episode of this env seed."""
    return int(episode_seed) + EVAL_SAMPLING_OFFSET


def action_noise_rng(episode_seed: int):
    """The noise added to the executed actions of the collected episode with this seed."""
    import numpy as np

    return np.random.default_rng([int(episode_seed), ACTION_NOISE_SALT])


def cabinet_rng(cabinet_id: int, kind: str):
    """The geometry of procedural cabinet ``cabinet_id`` of this kind ('drawer' or 'door')."""
    import numpy as np

    return np.random.default_rng([int(cabinet_id), 0 if kind == "drawer" else 1, CABINET_SALT])


def chair_rng(chair_id: int):
    """The geometry and physics of procedural swivel chair ``chair_id`` (bagbc.envs.chairs)."""
    import numpy as np

    return np.random.default_rng([int(chair_id), CHAIR_SALT])


def bucket_rng(bucket_id: int):
    """The geometry and physics of procedural bucket ``bucket_id`` (bagbc.envs.buckets)."""
    import numpy as np

    return np.random.default_rng([int(bucket_id), BUCKET_SALT])
