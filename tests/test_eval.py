"""Evaluation in the real simulator and the report (issue 5)."""

from __future__ import annotations

import json
import shutil

import pytest
from conftest import TINY_MODEL, run_cli

from bagbc.evaluate.episodes import EVAL_SEED_BASE


def _train(data, out, *extra):
    r = run_cli("train", "--data", str(data), "--out", str(out), "--preset", "cpu-small", "--batch-size", "16",
                "--steps", "30", *TINY_MODEL, *extra)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def runs(pick_small, tmp_path_factory):
    base = tmp_path_factory.mktemp("evalruns")
    return {"single": _train(pick_small, base / "single"),
            "ensemble": _train(pick_small, base / "ensemble", "--members", "2")}


def test_rollout_writes_well_formed_results(runs):
    run = runs["ensemble"]
    r = run_cli("eval", str(run), "--episodes", "2", "--max-steps", "12")
    assert r.returncode == 0, r.stderr
    res = json.loads((run / "eval" / "PickCube-v1-all-2ep-seeds0-12-steps-once" / "results.json").read_text())
    assert res["env_id"] == "PickCube-v1" and res["max_steps"] == 12 and res["members"] == 2
    eps = res["episodes"]
    assert len(eps) == 2
    for e in eps:
        assert e["length"] == 12 and isinstance(e["success_once"], bool) and isinstance(e["success_at_end"], bool)
        assert e["seed"] >= EVAL_SEED_BASE and e["object"] == "PickCube-v1"
        assert e["disagreement"] > 0  # two members disagree a little
        assert len(e["spread"]) == 12 and min(e["spread"]) > 0  # per step (issue 17)
        assert abs(sum(e["spread"]) / 12 - e["disagreement"]) < 1e-3 * e["disagreement"]
    assert len({e["seed"] for e in eps}) == 2
    s = res["summary"]["splits"]["all"]
    assert s["episodes"] == 2 and 0 <= s["success_once"] <= 1
    assert res["timing"]["env_steps"] == 24 and res["timing"]["steps_per_s"] > 0
    assert "success" in r.stderr + r.stdout
    w = res["summary"]["warning"]
    assert w["episodes"] == 2 and set(w) == {"episodes", "failures", "auroc_max_spread", "auroc_mean_spread",
                                             "auroc_length", "horizon", "episodes_at_horizon", "auroc_first_steps_spread"}
    assert "disagreement as a warning" in r.stderr + r.stdout
    assert "results -> " in r.stdout + r.stderr


def test_earlier_results_are_kept_and_reused(runs, tmp_path):
    """Each evaluation keeps its folder; the same settings reuse it unless --overwrite (issue 12.1)."""
    run = tmp_path / "run"
    shutil.copytree(runs["single"], run)
    shutil.rmtree(run / "eval", ignore_errors=True)
    args = ["eval", str(run), "--max-steps", "3"]
    assert run_cli(*args, "--episodes", "2").returncode == 0
    first = run / "eval" / "PickCube-v1-all-2ep-seeds0-3-steps-once" / "results.json"
    before = first.read_text()
    r = run_cli(*args, "--episodes", "1")
    assert r.returncode == 0, r.stderr
    assert first.read_text() == before  # not replaced
    assert (run / "eval" / "PickCube-v1-all-1ep-seeds0-3-steps-once" / "results.json").exists()
    r = run_cli(*args, "--episodes", "2")
    assert r.returncode == 0 and "reusing" in r.stdout + r.stderr and first.read_text() == before
    r = run_cli(*args, "--episodes", "2", "--overwrite")
    assert r.returncode == 0 and "reusing" not in r.stdout + r.stderr
    assert json.loads(first.read_text())["wall_seconds"] != json.loads(before)["wall_seconds"]
    # --out holding results of other settings: refused unless --overwrite
    out = first.parent
    r = run_cli(*args, "--episodes", "1", "--out", str(out))
    assert r.returncode == 2 and "other settings" in r.stderr and "episodes_per_round" in r.stderr
    assert json.loads(first.read_text())["episodes_per_round"] == 2


def test_parallel_envs_give_the_same_episodes(runs, tmp_path):
    run = runs["single"]
    one = run_cli("eval", str(run), "--episodes", "2", "--max-steps", "8", "--out", str(tmp_path / "a"))
    two = run_cli("eval", str(run), "--episodes", "2", "--max-steps", "8", "--num-envs", "2", "--out", str(tmp_path / "b"))
    assert one.returncode == 0 and two.returncode == 0, two.stderr
    a = json.loads((tmp_path / "a" / "results.json").read_text())["episodes"]
    b = json.loads((tmp_path / "b" / "results.json").read_text())["episodes"]
    assert [e["seed"] for e in a] == [e["seed"] for e in b]
    assert [round(e["return"], 4) for e in a] == [round(e["return"], 4) for e in b]


def test_seed_overlap_is_refused(runs, tmp_path):
    run = tmp_path / "overlap"
    shutil.copytree(runs["single"], run)
    meta_path = run / "model" / "model.json"
    meta = json.loads(meta_path.read_text())
    meta["train_seeds"]["PickCube-v1"].append(EVAL_SEED_BASE + 1)  # as if that seed had been a demonstration
    meta_path.write_text(json.dumps(meta))
    r = run_cli("eval", str(run), "--episodes", "2", "--max-steps", "5")
    assert r.returncode == 2 and "appear in the training data" in r.stderr
    r = run_cli("eval", str(run), "--episodes", "2", "--max-steps", "5", "--seeds", "3")
    assert r.returncode == 0, r.stderr  # other seeds do not overlap
    r = run_cli("eval", str(run), "--episodes", "2", "--max-steps", "5", "--allow-seed-overlap")
    assert r.returncode == 0, r.stderr


def _edited(run, tmp_path, name, fn):
    out = tmp_path / name
    shutil.copytree(run, out)
    p = out / "model" / "model.json"
    meta = json.loads(p.read_text())
    fn(meta)
    p.write_text(json.dumps(meta))
    return out


def test_bad_eval_input(runs, tmp_path):
    run = runs["single"]

    def fails(args, needle):
        r = run_cli("eval", *map(str, args))
        assert r.returncode == 2, r.stderr
        assert needle in r.stderr and "Traceback" not in r.stderr, r.stderr

    fails([run, "--env", "PushCube-v1"], "trained on")  # a checkpoint for another env
    fails([run, "--env", "PickCub-v1"], "unknown env id")
    fails([run, "--episodes", "0"], "at least 1")
    fails([run, "--seeds", "5", "5"], "repeats 5")
    fails([run, "--max-steps", "0"], "--max-steps must be at least 1")
    fails([run, "--num-envs", "0"], "--num-envs must be at least 1")
    fails([run, "--dropout-samples", "1"], "2 or more passes")
    fails([run, "--dropout-samples", "4", "--ray", "local"], "local env processes only")
    blocker = tmp_path / "file"
    blocker.write_text("")
    fails([run, "--episodes", "1", "--out", blocker / "sub"], "cannot write")
    layout = _edited(run, tmp_path, "layout", lambda m: m["state_layout"].append(["extra/obj_pose", 7]))
    fails([layout, "--episodes", "1", "--max-steps", "3"], "observation layout")
    mode = _edited(run, tmp_path, "mode", lambda m: m.update(control_mode="pd_joint_pos"))
    fails([mode, "--episodes", "1", "--max-steps", "3"], "control mode")
    assert not (layout / "eval").exists() and not (mode / "eval").exists()  # no empty folders left
    fails([tmp_path, "--episodes", "1"], "no bagbc model")
    # an ensemble's weights in a single learner's folder: one line, not the library's forty
    mixed = tmp_path / "mixed"
    shutil.copytree(run, mixed)
    shutil.copy(runs["ensemble"] / "model" / "model.safetensors", mixed / "model" / "model.safetensors")
    r = run_cli("eval", str(mixed), "--episodes", "1", "--max-steps", "2")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "cannot be loaded" in r.stderr, r.stderr


def test_report_renders_from_two_runs(runs, tmp_path):
    for run in runs.values():
        if not (run / "eval").exists():
            assert run_cli("eval", str(run), "--episodes", "2", "--max-steps", "6").returncode == 0
    out = tmp_path / "report"
    r = run_cli("report", str(runs["single"]), str(runs["ensemble"]), "--out", str(out))
    assert r.returncode == 0, r.stderr
    md = (out / "report.md").read_text()
    assert "| # | run | M | F | bootstrap |" in md  # the knobs that differ become columns
    assert "single" in md and "ensemble" in md and "PickCube-v1" in md
    for png in ("curves.png", "success.png"):
        data = (out / png).read_bytes()
        assert data[:4] == b"\x89PNG" and len(data) > 20_000
        assert f"]({png})" in md
    r = run_cli("report", str(tmp_path / "nothing"), "--out", str(out))
    assert r.returncode == 2 and "not a bagbc run folder" in r.stderr


def test_demo_runs_end_to_end_at_tiny_size(tmp_path):
    out = tmp_path / "demo"
    args = ["demo", "--env", "PickCube-v1", "--demos", "2", "--points", "128", "--steps", "10", "--members", "2",
            "--episodes", "1", "--max-steps", "4", "--out", str(out)]
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "demo.json").read_text())
    assert set(summary["results"]) == {"single", "ensemble2"}
    assert (out / "report" / "report.md").exists() and (out / "dataset" / "manifest.json").exists()
    r = run_cli(*args)  # a second run reuses every stage
    assert r.returncode == 0 and r.stderr.count("reusing") >= 5


def test_success_intervals_are_binomial_and_wilson():
    from bagbc.evaluate.summary import summarize
    from bagbc.stats import binomial_se, wilson_interval

    assert binomial_se(5, 20) == pytest.approx((0.25 * 0.75 / 20) ** 0.5)
    lo, hi = wilson_interval(0, 40)
    assert lo == 0.0 and 0.05 < hi < 0.1  # not empty at zero successes
    lo, hi = wilson_interval(20, 40)
    assert lo == pytest.approx(1 - hi) and lo < 0.5 < hi
    eps = [dict(split="train", round=0, object="a", success_once=i < 3, success_at_end=False, **{"return": 1.0},
                length=5, disagreement=0.0) for i in range(10)]
    s = summarize(eps)["splits"]["train"]
    assert s["successes"] == 3 and s["success_se"] == pytest.approx(binomial_se(3, 10))
    assert s["success_ci95"] == pytest.approx(list(wilson_interval(3, 10)))


def test_until_success_ends_an_episode_at_its_first_success(runs, tmp_path):
    from bagbc.evaluate.rollout import run_episodes
    from bagbc.policy import Policy

    policy = Policy.load(runs["single"], device="cpu")
    spec = policy.env_spec(max_steps=6)
    # PickCube counts as a success once the cube is at the goal; a constant policy never gets there,
    # so the episode runs to the limit either way; the flag must not cut a failing episode short
    eps, _ = run_episodes(policy, spec, [EVAL_SEED_BASE], until_success=True)
    assert eps[0]["length"] == 6 and not eps[0]["success_once"]


def test_until_success_ends_a_successful_episode_at_its_first_success(runs, pick_small):
    """A policy that replays a real demonstration's converted actions on that demonstration's
    seed succeeds before the demonstration ends; with ``until_success`` the episode stops at the
    first success, without it the episode runs to the limit (and still counts once)."""
    import h5py
    import numpy as np
    import torch

    from bagbc.evaluate.rollout import run_episodes
    from bagbc.policy import Policy

    with h5py.File(pick_small / "data.h5", "r") as f:
        start, length = int(f["episodes/start"][0]), int(f["episodes/length"][0])
        seed = int(f["episodes/seed"][0])
        actions = np.asarray(f["frames/action"][start:start + length])

    class Replay(Policy):
        def act_frames(self, batch):
            a = torch.from_numpy(actions[min(self.t, length - 1)])[None]
            self.t += 1
            return {"action": a, "spread": torch.zeros_like(a)}

    replay = Replay.load(runs["single"], device="cpu")
    limit = length + 10
    replay.t = 0
    early, _ = run_episodes(replay, replay.env_spec(max_steps=limit), [seed], until_success=True)
    replay.t = 0
    full, _ = run_episodes(replay, replay.env_spec(max_steps=limit), [seed], until_success=False)
    assert early[0]["success_once"] and full[0]["success_once"]
    assert early[0]["length"] <= length < full[0]["length"] == limit


def test_split_on_a_task_without_splits_is_refused(runs):
    r = run_cli("eval", str(runs["single"]), "--episodes", "1", "--max-steps", "2", "--split", "val")
    assert r.returncode == 2 and "no object splits" in r.stderr and "Traceback" not in r.stderr


def readme_snippet(marker: str) -> str:
    """The Python block between ``<!-- marker -->`` and ``<!-- /marker -->`` in README.md."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = text.split(f"<!-- {marker} -->", 1)[1].split(f"<!-- /{marker} -->", 1)[0]
    return block.split("```python\n", 1)[1].split("```", 1)[0]


def test_readme_python_loop_gives_the_episodes_of_bagbc_eval(runs, tmp_path, capsys):
    """Issue 14: the README's "Use from Python" loop, run as written (at a tiny size), gives the
    same episodes (success, return) as ``bagbc eval`` for the same seeds."""
    run = runs["ensemble"]
    code = readme_snippet("use-from-python")
    for old, new in (('"runs/push3"', repr(str(run))), ("policy.make_env()", "policy.make_env(max_steps=8)"),
                     ("range(1_000_000, 1_000_010)", "range(1_000_000, 1_000_002)")):
        assert old in code, f"the README snippet no longer has {old}"
        code = code.replace(old, new)
    exec(compile(code, "README.md", "exec"), {})
    lines = [l.split() for l in capsys.readouterr().out.splitlines() if l.strip()]
    got = [(int(s), ok == "True", float(r)) for s, ok, r in lines]
    r = run_cli("eval", str(run), "--episodes", "2", "--max-steps", "8", "--out", str(tmp_path / "e"))
    assert r.returncode == 0, r.stderr
    eps = json.loads((tmp_path / "e" / "results.json").read_text())["episodes"]
    assert got == [(e["seed"], e["success_once"], e["return"]) for e in eps]


def test_policy_act_needs_reset_and_returns_members(runs):
    from bagbc.errors import UserError
    from bagbc.policy import Policy

    policy = Policy.load(runs["ensemble"], device="cpu")
    assert policy.task == "PickCube-v1" and policy.tasks == ["PickCube-v1"]
    with pytest.raises(UserError, match="make_env"):
        policy.reset({})
    env = policy.make_env(max_steps=3)
    try:
        obs, _ = env.reset(seed=EVAL_SEED_BASE)
        with pytest.raises(UserError, match="reset"):
            policy.act(obs)
        policy.reset(obs, seed=EVAL_SEED_BASE)
        action, members, spread = policy.act(obs, return_members=True)
        assert action.shape == (1, 4) and members.shape == (2, 1, 4) and spread.shape == (1, 4)
        assert torch_allclose(members.mean(0), action) and float(spread.abs().sum()) > 0
        env.step(action)
    finally:
        env.close()
    with pytest.raises(UserError, match="trained on PickCube-v1"):
        policy.set_task("PullCube-v1")


def torch_allclose(a, b) -> bool:
    import torch

    return bool(torch.allclose(a, b, atol=1e-6))


def test_offline_action_error_on_demonstrations(runs, pick_small, pick_dataset):
    """``bagbc eval --offline``: per-episode action error on a dataset's frames, no simulation."""
    import numpy as np
    import torch

    from bagbc.data.dataset import Dataset
    from bagbc.policy import Policy

    run = runs["ensemble"]
    r = run_cli("eval", str(run), "--offline", str(pick_small))
    assert r.returncode == 0, r.stderr
    text = " ".join((r.stdout + r.stderr).split())  # the console wraps long lines
    assert "offline action error on 3 demonstrations" in text and "members alone" in text
    (folder,) = (run / "eval").glob("offline-ds-small-*")
    res = json.loads((folder / "results.json").read_text())
    ds = Dataset(pick_small)
    assert res["episodes"] == ds.num_episodes and res["frames"] == ds.num_frames and res["members"] == 2
    # the mean's squared error never exceeds the members' average (Jensen), and here it is below it
    assert res["action_mse"] < res["member_action_mse"]
    # episode 0 recomputed by hand through the policy
    policy = Policy.load(run, device="cpu")
    idx = ds.episode_frames([0])
    b = ds.read(idx)
    with torch.no_grad():
        a = policy.act_frames(b)["action"].float().numpy()
    want = float(((a - b["action"]) ** 2).mean(-1).mean())
    assert np.isclose(res["per_episode"][0]["action_mse"], want, rtol=1e-5)
    # a re-run reuses the results; a dataset in another control mode is refused in one line
    mtime = (folder / "results.json").stat().st_mtime_ns
    assert run_cli("eval", str(run), "--offline", str(pick_small)).returncode == 0
    assert (folder / "results.json").stat().st_mtime_ns == mtime
    bad = run_cli("eval", str(run), "--offline", str(pick_dataset))
    assert bad.returncode == 2 and "control mode" in bad.stderr and "Traceback" not in bad.stderr
