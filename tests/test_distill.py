"""Distillation of an ensemble into one learner, and the members' disagreement as a failure warning (issue 17)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from conftest import TINY_MODEL, run_cli

from bagbc.evaluate.warning import auroc, failure_warning


def test_auroc_on_constructed_inputs():
    fail = [1, 1, 1, 0, 0, 0]
    assert auroc([0.9, 0.8, 0.7, 0.3, 0.2, 0.1], fail) == 1.0  # every failure spreads more
    assert auroc([0.1, 0.2, 0.3, 0.7, 0.8, 0.9], fail) == 0.0  # inverted
    assert auroc([0.5] * 6, fail) == 0.5  # all tied: no signal
    assert auroc([0.2, 0.8, 0.2, 0.8], [1, 1, 0, 0]) == 0.5  # same scores in both classes
    assert auroc([0.5, 0.3, 0.5, 0.1], [True, True, False, False]) == (0.5 + 1.0 + 0.0 + 1.0) / 4  # pairs (0.5,0.5) (0.5,0.1) (0.3,0.5) (0.3,0.1)
    assert auroc([0.1, 0.2], [0, 0]) is None  # one class only: undefined
    rng = np.random.default_rng(0)  # against the pairwise definition, with many ties
    s, y = rng.integers(0, 4, 40).astype(float), rng.integers(0, 2, 40)
    pairs = [(a > b) + 0.5 * (a == b) for a in s[y == 1] for b in s[y == 0]]
    assert auroc(s, y) == pytest.approx(np.mean(pairs))
    w = failure_warning([{"success_once": False, "spread": [0.1, 0.9]}, {"success_once": True, "spread": [0.2, 0.3]},
                         {"success_once": True, "disagreement": 0.0}])  # an old episode without spread: left out
    assert {k: w[k] for k in ("episodes", "failures", "auroc_max_spread", "auroc_mean_spread")} == \
        {"episodes": 2, "failures": 1, "auroc_max_spread": 1.0, "auroc_mean_spread": 1.0}


def test_report_plots_spread_of_successful_and_failed_episodes(tmp_path):
    from bagbc.evaluate.results import eval_name
    from bagbc.evaluate.summary import summarize

    run = tmp_path / "ens"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({
        "config": {"data": ["/d"], "members": 2, "seed": 0}, "resolved": {
            "batch_size": 16, "members": 2, "feature_diversity": True, "bootstrap": True, "optimizer": "adamw",
            "schedule": "onecycle", "steps": 10, "model_preset": "small", "augment": {"rgb_permute": False}},
        "model_config": {"head_dropout": 0.0}, "datasets": [{"task": "PickCube-v1"}],
        "parameters_per_member": 1000, "device": "cpu"}))
    eps = [dict(split="all", round=0, object="PickCube-v1", success_once=j % 2 == 0, success_at_end=False,
                length=5, disagreement=0.1, spread=[0.1 * (1 + j % 2)] * (5 + j), seed=j, **{"return": 1.0})
           for j in range(4)]
    folder = run / "eval" / eval_name("PickCube-v1", "all", 4, [0], 12, True)
    folder.mkdir(parents=True)
    summary = summarize(eps)
    assert summary["warning"]["auroc_max_spread"] == 1.0
    (folder / "results.json").write_text(json.dumps({
        "env_id": "PickCube-v1", "split": "all", "rounds": [0], "episodes_per_round": 4, "max_steps": 12,
        "until_success": True, "members": 2, "summary": summary, "timing": {"steps_per_s": 1.0},
        "episodes": eps, "config": {"max_steps": 12}}))
    r = run_cli("report", str(run), "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "rep" / "spread-ens.png").stat().st_size > 1000
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "## Disagreement as a warning" in md and "max spread 1.000" in md and "spread-ens.png" in md


def _student_error(student, teacher, val) -> float:
    """Mean squared error of ``student``'s action to the teacher ensemble's, in the student's units."""
    b = {k: torch.from_numpy(np.ascontiguousarray(v[0])) for k, v in val.items()}
    want = teacher.act(b["xyz"], b["rgb"], b["group"], b["state"])["action"]
    got = student.act(b["xyz"], b["rgb"], b["group"], b["state"])["action"]
    return float(((student.normalize_action(got) - student.normalize_action(want)) ** 2).mean())


@pytest.fixture(scope="module")
def teacher(pick_small, tmp_path_factory):
    run = tmp_path_factory.mktemp("distill") / "teacher"
    r = run_cli("train", "--data", str(pick_small), "--out", str(run), "--preset", "cpu-small", "--batch-size", "16",
                "--steps", "30", "--members", "2", "--val-fraction", "0.34", *TINY_MODEL)
    assert r.returncode == 0, r.stderr
    return run


def test_distillation_lowers_the_error_to_the_ensemble(teacher, pick_small, tmp_path):
    from bagbc.data import Dataset
    from bagbc.model import Ensemble
    from bagbc.model.io import load_model
    from bagbc.train.data import TaskStreams

    student = tmp_path / "student"
    common = ["--steps", "40", "--lr", "3e-3", "--checkpoint-every", "20", "--log-every", "10"]
    r = run_cli("distill", str(teacher), "--out", str(student), *common)
    assert r.returncode == 0, r.stderr
    t_model, _ = load_model(teacher)
    s_model, meta = load_model(student)
    assert s_model.cfg.members == 1 and s_model.cfg.embed_dim == t_model.cfg.embed_dim == 32  # the teacher's architecture
    assert meta["distilled_from"]["members"] == 2 and meta["distilled_from"]["path"] == str((teacher / "model").resolve())
    assert json.loads((student / "run.json").read_text())["distilled_from"] == meta["distilled_from"]
    # held-out frames: the validation episodes of the teacher's run (same seed and split), unseen by both
    streams = TaskStreams([Dataset(pick_small)], members=1, seed=0, bootstrap=False, val_fraction=0.34)
    val = streams.val_batch()
    assert val is not None and val["xyz"].shape[1] > 0
    before = Ensemble(s_model.cfg)  # the student as initialised (initialisation depends only on the config)
    before.load_state_dict({k: v for k, v in s_model.state_dict().items() if k in dict(before.named_buffers())},
                           strict=False)
    before.eval()
    err0, err1 = _student_error(before, t_model, val), _student_error(s_model, t_model, val)
    print("student error to the ensemble before, after:", err0, err1)
    assert err1 < 0.5 * err0, (err0, err1)
    rows = [json.loads(l) for l in (student / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["val_loss"] < rows[0]["val_loss"] and "val_loss_expert" in rows[-1]

    # resumed from its middle checkpoint, the run ends bit for bit where the uninterrupted one did
    again = tmp_path / "again"
    shutil.copytree(student, again)
    shutil.rmtree(again / "model")
    shutil.rmtree(again / "checkpoints" / "step_0000040")
    (again / "checkpoints" / "latest").write_text("step_0000020")
    r = run_cli("distill", "--resume", str(again))
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stderr + r.stdout
    a, b = load_model(student)[0].state_dict(), load_model(again)[0].state_dict()
    for k in a:
        assert torch.equal(a[k], b[k]), k

    # the student evaluates like any other model; its rollout keeps the per-step spread
    r = run_cli("eval", str(student), "--episodes", "1", "--max-steps", "4")
    assert r.returncode == 0, r.stderr
    res = json.loads((student / "eval" / "PickCube-v1-all-1ep-seeds0-4-steps-once" / "results.json").read_text())
    assert res["members"] == 1 and len(res["episodes"]) == 1
    assert res["episodes"][0]["spread"] == [0.0] * res["episodes"][0]["length"]
    assert res["summary"]["warning"]["episodes"] == 1


def test_distill_bad_input(teacher, tmp_path, capsys):
    from bagbc.cli import main  # in this process: each case fails before anything is trained

    def fails(*argv) -> str:
        assert main(list(argv)) == 2
        err = capsys.readouterr().err
        assert err.startswith("bagbc: error: ") and "Traceback" not in err
        return err

    assert "give the teacher" in fails("distill", "--out", str(tmp_path / "s"))
    assert "the input" in fails("distill", str(teacher), "--out", str(teacher / "student"))
    assert "no bagbc model" in fails("distill", str(tmp_path / "nothing"), "--out", str(tmp_path / "s"))
    assert "--resume continues" in fails("distill", "--resume", str(tmp_path / "s"), "--steps", "5")
    assert "--augment-share" in fails("distill", str(teacher), "--out", str(tmp_path / "s"), "--augment-share", "0")
    assert not (tmp_path / "s").exists()


def test_student_learns_from_other_data_observed_alike(teacher, pick_raw, pull_small, tmp_path):
    """--data: the teacher's demonstrations converted without their idle start are the student's
    frames (labelled by the teacher); data of another task are refused in one line."""
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.model.io import load_model
    from bagbc.sim.observe import ObsConfig

    trimmed = convert(ConvertConfig(raw=pick_raw, out=tmp_path / "trimmed", control_mode="pd_ee_delta_pos",
                                    obs=ObsConfig(points=256, camera=(64, 64)), drop_idle_start=True))
    student = tmp_path / "student"
    r = run_cli("distill", str(teacher), "--out", str(student), "--data", str(trimmed), "--steps", "4",
                "--checkpoint-every", "4")
    assert r.returncode == 0, r.stderr
    _, meta = load_model(student)
    assert [d["path"] for d in meta["datasets"]] == [str(trimmed)] and meta["distilled_from"]["members"] == 2
    r = run_cli("distill", str(teacher), "--out", str(tmp_path / "other"), "--data", str(pull_small), "--steps", "4")
    assert r.returncode == 2 and "another tasks" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "other" / "model").exists()


def test_runs_from_before_the_new_fields_count_as_trained_with_their_defaults(tmp_path):
    """A finished run whose run.json predates ``augment_share`` and ``teacher`` is not retrained
    by the sweep, demo or studies (stages.trained_with), and shares a report row with a new one."""
    from pathlib import Path

    from bagbc.report.report import seed_groups
    from bagbc.stages import trained_with
    from bagbc.train.config import config_dict, train_config

    cfg = train_config(data=[tmp_path / "d"], out=tmp_path / "run", steps=7)
    old = {k: v for k, v in {**config_dict(cfg), "data": [str((tmp_path / "d").resolve())]}.items()
           if k not in ("augment_share", "teacher")}
    (tmp_path / "run" / "model").mkdir(parents=True)
    (tmp_path / "run" / "model" / "model.safetensors").write_bytes(b"")
    (tmp_path / "run" / "run.json").write_text(json.dumps({"config": old}))
    assert trained_with(Path(cfg.out), cfg)
    assert not trained_with(Path(cfg.out), train_config(data=cfg.data, out=cfg.out, steps=7, augment_share=0.5))
    assert len(seed_groups([{"config": old}, {"config": {**config_dict(cfg), "data": old["data"], "seed": 1}}])) == 1


def test_student_settings_come_from_the_teacher_run(tmp_path):
    from bagbc.train.distill import DistillConfig, student_config

    data = tmp_path / "data"
    data.mkdir()
    run = tmp_path / "teacher"
    (run / "model").mkdir(parents=True)
    (run / "model" / "model.safetensors").write_bytes(b"")
    (run / "model" / "model.json").write_text(json.dumps({"datasets": [{"path": str(data), "task": "PickCube-v1"}]}))
    (run / "run.json").write_text(json.dumps({
        "config": {"data": [str(data)], "preset": "cpu-small", "steps": 30, "batch_size": 16, "members": 2,
                   "bootstrap": True, "model": {"embed_dim": 32}, "seed": 3, "wandb": "teacher-project"},
        "resolved": {"val_fraction": 0.1}}))
    tc = student_config(DistillConfig(teacher=run, out=tmp_path / "s"))
    assert tc.log.wandb is None  # the teacher's W&B project is not the student's
    e, o = tc.ensemble, tc.optim
    assert (e.members, e.bootstrap, e.feature_diversity, o.steps, o.batch_size, tc.model.embed_dim, tc.seed) == \
        (1, None, None, 30, 16, 32, 3)  # the teacher's architecture and optimisation, one member
    assert tc.distill.teacher == (run / "model").resolve() and tc.data == [data]
    assert tc.inputs.augment and tc.inputs.augment_share == 0.5
    tc = student_config(DistillConfig(teacher=run, out=tmp_path / "s", preset="baseline", steps=9))
    assert (tc.preset, tc.optim.steps, tc.optim.batch_size, tc.model.embed_dim, tc.seed, tc.inputs.val_fraction) == \
        ("baseline", 9, None, None, 3, 0.1)  # the preset's settings; the teacher's validation episodes held out


def test_dagger_rounds_add_frames_labelled_by_the_teacher_and_resume_exactly(teacher, tmp_path):
    from bagbc.model.io import load_model
    from bagbc.train.dagger import DAGGER_SEED_BASE, dagger_seeds

    assert dagger_seeds(1, 3) == [DAGGER_SEED_BASE + 3, DAGGER_SEED_BASE + 4, DAGGER_SEED_BASE + 5]
    student = tmp_path / "student"
    args = ["--steps", "6", "--checkpoint-every", "3", "--log-every", "3", "--dagger-episodes", "1",
            "--dagger-rounds", "2", "--dagger-max-steps", "3"]
    r = run_cli("distill", str(teacher), "--out", str(student), *args)
    assert r.returncode == 0, r.stderr
    out = r.stdout + r.stderr
    assert "dagger round 0" in out and "by the teacher" in out and "dagger round 1" in out and "by the student" in out
    t_model, _ = load_model(teacher)
    for j in (0, 1):
        z = np.load(student / "dagger" / f"round_{j}.npz")
        n = len(z["0/state"])
        assert 1 <= n <= 3 and z["0/xyz"].shape[1:] == (256, 3) and z["0/action"].shape == (n, 4)
    z = np.load(student / "dagger" / "round_0.npz")  # labelled by the teacher: its mean action on the frame
    want = t_model.act(*(torch.from_numpy(z[f"0/{k}"]) for k in ("xyz", "rgb", "group", "state")))["action"]
    assert torch.allclose(torch.from_numpy(z["0/action"]), want, atol=1e-5)
    meta = load_model(student)[1]["distilled_from"]
    assert meta["dagger_episodes"] == 1 and meta["dagger_rounds"] == 2
    # resumed at the step where round 1 starts, its frames gone: rolled out again by the same student
    again = tmp_path / "again"
    shutil.copytree(student, again)
    shutil.rmtree(again / "model")
    shutil.rmtree(again / "checkpoints" / "step_0000006")
    (again / "checkpoints" / "latest").write_text("step_0000003")
    (again / "dagger" / "round_1.npz").unlink()
    r = run_cli("distill", "--resume", str(again))
    assert r.returncode == 0, r.stderr
    assert np.array_equal(np.load(again / "dagger" / "round_1.npz")["0/xyz"], np.load(student / "dagger" / "round_1.npz")["0/xyz"])
    a, b = load_model(student)[0].state_dict(), load_model(again)[0].state_dict()
    for k in a:
        assert torch.equal(a[k], b[k]), k
