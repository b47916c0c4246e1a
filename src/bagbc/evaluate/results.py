"""Where evaluations are kept and when they are reused: one folder per evaluation, named by its
settings, its results.json recording the weights it measured (the result store)."""

from __future__ import annotations

import json
from pathlib import Path

from bagbc.errors import UserError


#: The settings that make an evaluation's results what they are (its folder name and identity).
RESULT_SETTINGS = ("env_id", "split", "rounds", "episodes_per_round", "max_steps", "until_success", "balanced",
                   "objects")


def _seed_text(seeds: list[int]) -> str:
    s = list(seeds)
    if len(s) > 2 and s == list(range(s[0], s[0] + len(s))):
        return f"{s[0]}-{s[-1]}"
    return "_".join(map(str, s))


def eval_name(env_id: str, split: str, episodes: int, seeds: list[int], max_steps: int | None,
              until_success: bool, balanced: bool = False, objects: int | None = None) -> str:
    """An evaluation's folder name, made of its settings, e.g.
    ``PickCube-v1-all-50ep-seeds0-auto-steps-once`` (``auto``: the model's default step limit;
    ``once``: episodes end at their first success, ``full``: they run to the limit; ``-balanced``:
    objects balanced over the episodes)."""
    steps = "auto" if max_steps is None else str(max_steps)
    return (f"{env_id}-{split}-{episodes}ep-seeds{_seed_text(seeds)}-{steps}-steps-"
            f"{'once' if until_success else 'full'}{'-balanced' if balanced else ''}"
            f"{f'-{objects}objects' if objects else ''}")


def result_settings(res: dict) -> dict:
    """The identifying settings of a results.json (as requested: an unset step limit stays None)."""
    cfg = res.get("config", {})
    return {"env_id": res.get("env_id"), "split": res.get("split"), "rounds": list(res.get("rounds", [])),
            "episodes_per_round": res.get("episodes_per_round"),
            "max_steps": cfg.get("max_steps", res.get("max_steps")),
            "until_success": res.get("until_success", True), "balanced": bool(res.get("balanced", False)),
            "objects": res.get("objects")}


def requested_settings(cfg, env_id: str) -> dict:
    return {"env_id": env_id, "split": cfg.split, "rounds": list(cfg.seeds), "episodes_per_round": cfg.episodes,
            "max_steps": cfg.max_steps, "until_success": cfg.until_success, "balanced": cfg.balanced,
            "objects": cfg.objects}


def prepare_out(out: Path) -> Path:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as e:
        raise UserError(f"cannot write to {out}: {e.strerror}") from None
    return out


def results_folder(cfg, env_id: str) -> Path:
    """Where ``bagbc eval`` writes results.json (and videos): --out, else the model's evaluation
    folder (:func:`bagbc.model.io.eval_home`) / <:func:`eval_name` of the settings>, so that each
    evaluation keeps its own results."""
    if cfg.out is not None:
        return Path(cfg.out)
    from bagbc.model.io import eval_home, find_model_folder

    return eval_home(find_model_folder(cfg.model)) / eval_name(env_id, cfg.split, cfg.episodes, list(cfg.seeds),
                                                               cfg.max_steps, cfg.until_success, cfg.balanced,
                                                               cfg.objects)


def reusable_results(cfg, env_id: str) -> dict | None:
    """The existing results of an evaluation with these settings of this very model (its weights'
    hash), None when there are none or with --overwrite. Results of other settings where these
    would go are refused; results of another model are refused under --out and replaced in the
    model's own evaluation folder (the run trained on since)."""
    from bagbc.model.io import find_model_folder, weights_hash

    path = results_folder(cfg, env_id) / "results.json"
    if not path.exists():
        return None
    try:
        res = json.loads(path.read_text())
        if not isinstance(res, dict):
            res = None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        res = None
    if cfg.overwrite:
        return None
    if res is None:
        raise UserError(f"{path} is unreadable; pass --overwrite to evaluate again")
    want, have = requested_settings(cfg, env_id), result_settings(res)
    if want != have:
        diff = "; ".join(f"{k}: there {have[k]!r}, asked {want[k]!r}" for k in want if want[k] != have[k])
        raise UserError(f"{path} holds an evaluation with other settings ({diff}); choose another --out "
                        "or pass --overwrite to replace it")
    return res if same_model(res, weights_hash(find_model_folder(cfg.model)), path, cfg.out is not None) else None


def same_model(res: dict, here: str, path: Path, explicit_out: bool) -> bool:
    """Whether results measured the model whose weights hash to ``here``. Another model's results
    are refused under an explicit --out; in the model's own evaluation folder they are of an earlier
    state of it (a run trained on since) and are measured again."""
    if res.get("model_sha256") == here:
        return True
    was = str(res.get("model_sha256") or "unrecorded")[:12]
    if explicit_out:
        raise UserError(f"{path} holds the evaluation of another model ({res.get('model', '?')}, weights {was}; "
                        f"this one {here[:12]}); choose another --out or pass --overwrite to replace it")
    from bagbc.progress import console

    console.print(f"{path} measured another state of this model (weights {was}, now {here[:12]}): evaluating again")
    return False


