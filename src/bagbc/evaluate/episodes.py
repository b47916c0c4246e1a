"""Which episodes an evaluation runs: its object splits, each episode's seed, and (balanced) each
episode's object, checked against the model's training seeds and the split's declared objects.
The same for every policy evaluated so, which is what a paired comparison needs."""

from __future__ import annotations

from bagbc.errors import UserError

#: Evaluation episode seeds live far from collection's (which start at 0): round r, episode i.
EVAL_SEED_BASE = 1_000_000


def balanced_objects(episodes: int, objects: int | None = None) -> list[int]:
    """Balanced evaluation's object of each episode of a split, by index: episode i runs object
    i mod N of the split's first N objects (all K of them by default: the env takes the index
    modulo K), the same for every policy and round."""
    return [i % objects if objects else i for i in range(episodes)]


def episode_seeds(rounds: list[int], episodes: int) -> dict[int, list[int]]:
    """Per seed round, its episodes' seeds."""
    return {r: [EVAL_SEED_BASE * (r + 1) + i for i in range(episodes)] for r in rounds}


def check_seeds(meta: dict, task: str, seeds: dict[int, list[int]], allow: bool) -> None:
    """No episode seed of a training demonstration (unless ``allow``: not an honest test)."""
    train = set(meta.get("train_seeds", {}).get(task, []))
    overlap = sorted(train & {s for v in seeds.values() for s in v})
    if overlap and not allow:
        raise UserError(f"{len(overlap)} evaluation episode seed(s) appear in the training data "
                        f"(e.g. {overlap[:3]}); pick other --seeds, or --allow-seed-overlap for a non-honest check")


def object_splits(env_id: str, split: str) -> list[str]:
    """The object splits ``--split`` names for ``env_id`` ("all": each of them, or the one "all" of
    a task without splits)."""
    from bagbc.tasks import get_task, split_env_ids

    avail = get_task(env_id).splits
    if not avail:
        if split != "all":
            raise UserError(f"{env_id} has no object splits; --split {split} applies to: {', '.join(split_env_ids())}")
        return ["all"]
    if split != "all" and split not in avail:
        raise UserError(f"{env_id} has the splits {', '.join(avail)}, not '{split}'")
    return list(avail) if split == "all" else [split]


def first_objects(env_id: str, split: str, objects: int | None) -> list | None:
    """--objects N takes the split's first N objects (returned; None without N): there must be as many."""
    from bagbc.tasks import get_task

    if not objects:
        return None
    known = get_task(env_id).objects(split)
    if not known:
        raise UserError(f"--objects {objects}: {env_id} has no objects declared for its {split} split")
    if objects > len(known):
        raise UserError(f"--objects {objects}: the {split} split of {env_id} has only {len(known)} objects")
    return list(known[:objects])


def split_episodes(policy, env_id: str, split: str, steps: int, episodes: int, balanced: bool,
                   objects: int | None):
    """One split's env spec and each episode's object index (balanced: episode i runs object i mod
    N; else None, and with ``objects`` the env draws among the split's first N only)."""
    first = first_objects(env_id, split, objects)
    spec = policy.env_spec(steps, split=None if split == "all" else split,
                           **({"object_ids": first} if first and not balanced else {}))
    return spec, (balanced_objects(episodes, objects) if balanced and split != "all" else None)
