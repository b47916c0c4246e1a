"""The gauge (bagbc gauge): which part of a task a learner falls short at, the expert driving the rest."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli

from bagbc.experiments.gauge import coach, mixed_action

CAB, CHAIR, BUCKET = "BagbcOpenDrawer-v1", "BagbcPushChair-v1", "BagbcMoveBucket-v1"


def test_the_expert_takes_over_the_part_asked_for_and_the_phase_switches_at_the_latch():
    c = coach(CAB)
    learner, expert = np.zeros(7, np.float32), lambda: np.arange(1, 8, dtype=np.float32)
    assert not mixed_action(learner, expert, "none", False, c).any()
    assert mixed_action(learner, expert, "translation", False, c).tolist() == [1, 2, 3, 0, 0, 0, 0]
    assert mixed_action(learner, expert, "gripper", True, c).tolist() == [0] * 6 + [7]
    assert mixed_action(learner, expert, "approach", False, c).all()  # the expert until the tool is at the handle
    assert not mixed_action(learner, expert, "approach", True, c).any()
    assert not mixed_action(learner, expert, "grasp", False, c).any() and mixed_action(learner, expert, "grasp", True, c).all()
    assert mixed_action(learner, expert, "expert", False, c).tolist() == list(range(1, 8))
    assert not learner.any()  # the learner's own action is left as it was
    for env_id in (CHAIR, BUCKET):  # the mobile robot's 20 numbers: left arm 0-6, its gripper 7, base 17-19
        m = coach(env_id)
        learner, expert = np.zeros(20, np.float32), lambda: np.arange(1, 21, dtype=np.float32)
        assert np.flatnonzero(mixed_action(learner, expert, "gripper", False, m)).tolist() == [7]
        assert np.flatnonzero(mixed_action(learner, expert, "arm", False, m)).tolist() == list(range(7))
        assert np.flatnonzero(mixed_action(learner, expert, "base", False, m)).tolist() == [17, 18, 19]
        assert mixed_action(learner, expert, "carry", True, m).all() and not mixed_action(learner, expert, "carry", False, m).any()


def test_the_cabinet_switch_is_the_tool_at_the_handle_and_the_chairs_a_hold():
    c = coach(CAB)
    at = {"tcp_p": np.zeros(3), "handle": np.array([0.02, 0.0, 0.0])}
    assert c.switch(at) and not c.switch({**at, "handle": np.array([0.05, 0.0, 0.0])})
    assert abs(c.closest(at) - 0.02) < 1e-9
    from bagbc.envs.chair_expert import GRASP_DEPTH

    grip = np.array([1.0, 2.0, 0.9])
    at = grip - np.array([0.0, 0.0, GRASP_DEPTH])  # the tool where the expert grips

    def state(tool, finger):
        return {"grip": grip, "tcp_p": tool, "finger": finger}

    b = coach(BUCKET)  # the bar held: fingers closed on something with the tool at the bar
    from bagbc.envs.bucket_expert import CLOSED_Q, EMPTY_Q
    from bagbc.envs.bucket_expert import GRASP_DEPTH as BAR_DEPTH

    bar = grip - np.array([0.0, 0.0, BAR_DEPTH])
    closing = (EMPTY_Q + CLOSED_Q) / 2
    assert b.switch({"grip": grip, "tcp_p": bar, "finger": closing}) and b.closest({"grip": grip, "tcp_p": bar}) < 1e-9
    assert not b.switch({"grip": grip, "tcp_p": bar + np.array([0.2, 0.0, 0.0]), "finger": closing})  # shut on air
    assert not b.switch({"grip": grip, "tcp_p": bar, "finger": 0.04})  # open at the bar
    m = coach(CHAIR)
    assert m.switch(state(at, 0.03)) and m.closest(state(at, 0.03)) < 1e-9  # closed on the back
    assert not m.switch(state(at, 0.002))  # closed on nothing
    assert not m.switch(state(at, 0.04))  # open
    assert not m.switch(state(at + np.array([0.05, 0.0, 0.0]), 0.03))  # closed 5 cm away


def test_a_gauge_trains_the_state_learner_evaluates_each_part_on_the_same_episodes_and_reuses_them(tmp_path):
    out = tmp_path / "g"
    args = ["gauge", "drawer", "--out", str(out), "--demos", "2", "--steps", "5", "--episodes", "1",
            "--splits", "val", "--expert-drives", "none", "gripper", "expert"]
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    record = json.loads((out / "gauge.json").read_text())
    evals = {e["part"]: e for e in record["evaluations"]}
    assert set(evals) == {"none", "gripper", "expert"} and all(e["split"] == "val" for e in evals.values())
    assert len({e["per_episode"][0]["object"] for e in evals.values()}) == 1  # the same episode for every part
    assert evals["expert"]["per_episode"][0]["success"]  # the expert alone solves it: the ceiling
    assert evals["expert"]["per_episode"][0]["switched"] and evals["expert"]["per_episode"][0]["closest"] < 0.03
    assert not evals["none"]["per_episode"][0]["success"]  # a 5-step learner does not
    run = json.loads((out / "state-learner-s0" / "run.json").read_text())["config"]
    assert run["preset"] == "state-mlp" and run["steps"] == 5
    # again: every stage and evaluation reused, nothing rolled out; its page from gauge.json alone
    r = run_cli(*args, "--page", str(tmp_path / "page.md"))
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "gauge.json").read_text())["evaluations"] == record["evaluations"]
    assert " ...\n" not in r.stdout + r.stderr
    from bagbc.experiments.gauge import gauge_page

    page = (tmp_path / "page.md").read_text()
    assert page == gauge_page(json.loads((out / "gauge.json").read_text()))
    assert "| expert | 1/1 |" in page and "| none | 0/1 |" in page and "## val objects" in page
    # a part the task does not have, a policy of another task: one line each
    r = run_cli("gauge", "drawer", "--out", str(out), "--demos", "2", "--steps", "5", "--expert-drives", "base")
    assert r.returncode == 2 and "drawer's parts are" in r.stderr and "Traceback" not in r.stderr, r.stderr
    r = run_cli("gauge", "chair", "--out", str(tmp_path / "c"), "--policy", str(out / "state-learner-s0"))
    assert r.returncode == 2 and "not of BagbcPushChair-v1" in r.stderr and "Traceback" not in r.stderr, r.stderr
    r = run_cli("gauge", "sofa")
    assert r.returncode == 2 and "no gauge for 'sofa'" in r.stderr, r.stderr


@pytest.mark.parametrize("bad", [["--episodes", "0"], ["--splits", "everything"]])
def test_a_gauge_refuses_bad_settings_before_it_collects(tmp_path, bad):
    r = run_cli("gauge", "door", "--out", str(tmp_path / "g"), *bad)
    assert r.returncode == 2 and "Traceback" not in r.stderr and not (tmp_path / "g" / "demos").exists(), r.stderr


def test_a_gauge_whose_expert_fails_too_often_names_the_gauges_own_options(tmp_path, monkeypatch):
    """Collect's advice (--max-attempts, --allow-fewer) names options the gauge lacks: the gauge gives its own."""
    import dataclasses

    import bagbc.tasks
    from bagbc.errors import UserError
    from bagbc.experiments.gauge import GaugeConfig, gauge

    real, calls = bagbc.tasks.get_task, []

    def first_seed_only(env_id):  # the expert solves the first seed it is given and fails every other
        task = real(env_id)
        return dataclasses.replace(task, expert=lambda env, seed: calls.append(seed) or (
            task.expert(env, seed=seed) if len(calls) == 1 else -1))

    monkeypatch.setattr(bagbc.tasks, "get_task", first_seed_only)
    with pytest.raises(UserError, match=r"only 1 of 2 demonstrations succeeded \(30 seeds tried\).*lower "
                                        r"--action-noise or --demos") as e:
        gauge(GaugeConfig(task="drawer", out=tmp_path / "g", demos=2, steps=5, episodes=1, splits=["val"]))
    assert "--max-attempts" not in str(e.value) and "--allow-fewer" not in str(e.value)
    assert len(calls) == 30 and not (tmp_path / "g" / "demos" / "BagbcOpenDrawer-v1.h5").exists()
