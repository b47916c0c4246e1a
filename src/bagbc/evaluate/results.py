"""Where evaluations are kept and when they are reused: one folder per evaluation, named by its
settings, its results.json recording the weights it measured (the result store)."""

from __future__ import annotations

import json
import shutil
from contextlib import contextmanager
from pathlib import Path

from bagbc.errors import UserError
from bagbc.files import write_json_atomic


#: The settings that make an evaluation's results what they are (its folder name and identity).
RESULT_SETTINGS = ("env_id", "split", "rounds", "episodes_per_round", "max_steps", "until_success", "balanced",
                   "objects", "dropout_samples")


def _seed_text(seeds: list[int]) -> str:
    s = list(seeds)
    if len(s) > 2 and s == list(range(s[0], s[0] + len(s))):
        return f"{s[0]}-{s[-1]}"
    return "_".join(map(str, s))


def eval_name(env_id: str, split: str, episodes: int, seeds: list[int], max_steps: int | None,
              until_success: bool, balanced: bool = False, objects: int | None = None,
              dropout_samples: int = 0) -> str:
    """An evaluation's folder name, made of its settings, e.g.
    ``PickCube-v1-all-50ep-seeds0-auto-steps-once`` (``auto``: the model's default step limit;
    ``once``: episodes end at their first success, ``full``: they run to the limit; ``-balanced``:
    objects balanced over the episodes; ``-dropoutK``: K passes with dropout on per step)."""
    steps = "auto" if max_steps is None else str(max_steps)
    return (f"{env_id}-{split}-{episodes}ep-seeds{_seed_text(seeds)}-{steps}-steps-"
            f"{'once' if until_success else 'full'}{'-balanced' if balanced else ''}"
            f"{f'-{objects}objects' if objects else ''}{f'-dropout{dropout_samples}' if dropout_samples else ''}")


def result_settings(res: dict) -> dict:
    """The identifying settings of a results.json (as requested: an unset step limit stays None)."""
    cfg = res.get("config", {})
    return {"env_id": res.get("env_id"), "split": res.get("split"), "rounds": list(res.get("rounds", [])),
            "episodes_per_round": res.get("episodes_per_round"),
            "max_steps": cfg.get("max_steps", res.get("max_steps")),
            "until_success": res.get("until_success", True), "balanced": bool(res.get("balanced", False)),
            "objects": res.get("objects"), "dropout_samples": int(res.get("dropout_samples") or 0)}


def requested_settings(cfg, env_id: str) -> dict:
    return {"env_id": env_id, "split": cfg.split, "rounds": list(cfg.seeds), "episodes_per_round": cfg.episodes,
            "max_steps": cfg.max_steps, "until_success": cfg.until_success, "balanced": cfg.balanced,
            "objects": cfg.objects, "dropout_samples": int(getattr(cfg, "dropout_samples", 0) or 0)}


class ResultStore:
    """One evaluation's folder (results.json, videos): --out, else the model's evaluation folder
    (``ModelFolder.eval_home``) / the eval_name of the settings, so that each evaluation keeps
    its own results; reused for the same settings of the same weights, written atomically, and
    removed again when the evaluation ends before writing (one writer: the caller holds its lock)."""

    def __init__(self, folder: Path, explicit: bool):
        self.folder, self.explicit = Path(folder), explicit

    @classmethod
    def for_eval(cls, cfg, env_id: str, home: Path) -> "ResultStore":
        """The store of ``cfg``'s evaluation on ``env_id``: --out, else under the model's evaluation
        folder ``home`` (:attr:`bagbc.model.io.ModelFolder.eval_home`)."""
        if cfg.out is not None:
            return cls(Path(cfg.out), True)
        name = eval_name(env_id, cfg.split, cfg.episodes, list(cfg.seeds), cfg.max_steps, cfg.until_success,
                         cfg.balanced, cfg.objects, cfg.dropout_samples)
        return cls(Path(home) / name, False)

    @property
    def path(self) -> Path:
        return self.folder / "results.json"

    def reusable(self, want: dict, model_hash: str, overwrite: bool) -> dict | None:
        """The results kept here if they are of these settings (``want``) and of the weights hashing
        to ``model_hash``; None when there are none or with ``overwrite``. Results of other settings
        are refused; results of another model are refused under --out and measured again in the
        model's own evaluation folder (the run trained on since)."""
        path = self.path
        if not path.exists() or overwrite:
            return None
        try:
            res = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError, UnicodeDecodeError):
            res = None
        if not isinstance(res, dict):
            raise UserError(f"{path} is unreadable; pass --overwrite to evaluate again")
        have = result_settings(res)
        if want != have:
            diff = "; ".join(f"{k}: there {have[k]!r}, asked {want[k]!r}" for k in want if want[k] != have[k])
            raise UserError(f"{path} holds an evaluation with other settings ({diff}); choose another --out "
                            "or pass --overwrite to replace it")
        return res if same_model(res, model_hash, path, self.explicit) else None

    @contextmanager
    def writing(self):
        """The folder made writable for the evaluation inside; removed (what this made of it) if the
        evaluation ends without results, so no empty or half folder looks like one."""
        created = next((p for p in reversed([self.folder, *self.folder.parents]) if not p.exists()), None)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            probe = self.folder / ".write-test"
            probe.write_text("ok")
            probe.unlink()
        except OSError as e:
            raise UserError(f"cannot write to {self.folder}: {e.strerror}") from None
        try:
            yield self
        except BaseException:
            if created is not None:
                shutil.rmtree(created, ignore_errors=True)
            raise

    def write(self, res: dict) -> None:
        write_json_atomic(self.path, res)


def find_elsewhere(folders, name: str, want: dict, model_hash: str, num_envs: int) -> tuple[Path, dict] | None:
    """The first results.json under ``folders`` (at any depth, in an evaluation folder named
    ``name``) that measured the weights hashing to ``model_hash`` with these settings (``want``) and
    as many parallel envs, with its results; None when there is none."""
    for folder in folders:
        for path in sorted(Path(folder).glob(f"**/eval/{name}/results.json")):
            try:
                res = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError, UnicodeDecodeError):
                continue
            if isinstance(res, dict) and res.get("model_sha256") == model_hash and res.get("num_envs") == num_envs \
                    and result_settings(res) == want:
                return path, res
    return None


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


