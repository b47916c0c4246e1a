"""The experiments layer: a declared study run end to end at a tiny size, its stages reused, its
page regenerated from its record."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml
from conftest import run_cli
from bagbc.errors import UserError

TINY = Path(__file__).resolve().parent.parent / "experiments" / "tiny-bagging.yaml"


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "tiny"
    r = run_cli("study", "run", str(TINY), "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out, r.stdout + r.stderr


def test_a_study_runs_end_to_end_and_every_arm_sees_the_same_episodes(tiny_study):
    out, log = tiny_study
    study = json.loads((out / "study.json").read_text())
    cells = study["tasks"]["drawer"]["arms"]
    assert set(cells) == {"single", "bag3"}
    objects = {arm: sorted(c["val"]["per_object"]) for arm, c in cells.items()}
    assert all(o == ["drawer-2000", "drawer-2001", "drawer-2002"] for o in objects.values())  # 3 objects, 2 each
    for c in cells.values():
        assert c["val"]["seeds"] == [0, 1] and c["val"]["episodes_per_seed"] == 6
    for arm in ("single", "bag3"):
        res = json.loads(next((out / "arms" / "drawer" / f"{arm}-s0" / "eval").glob("*/results.json")).read_text())
        assert [e["object"] for e in res["episodes"]] == [f"drawer-{2000 + i % 3}" for i in range(6)]
        assert res["balanced"] and res["objects"] == 3
    # the arms are the pools' first members: single is the first of the plain pool's two, bag3 all of bag's
    assert json.loads((out / "arms/drawer/bag3-s0/assembly.json").read_text())["members"] == 3
    assert json.loads((out / "arms/drawer/single-s0/assembly.json").read_text())["sources"][0]["taken"] == [0]
    p = study["primary"]
    assert (p["arm"], p["reference"], p["split"]) == ("bag3", "single", "val") and "paired" in p["method"]
    assert study["timings_seconds"]["train"] > 0 and study["timings_seconds"]["eval"] > 0
    assert "eval drawer bag3-s1 val:" in log  # each stage timed


def test_objects_without_balance_draw_among_the_first_n_as_a_split_of_n_would(tiny_study, tmp_path):
    """bagbc eval --objects N without --balanced: each episode draws its object among the split's
    first N, exactly the draw of an env whose split holds those N (how an earlier, smaller split's
    episodes are run again)."""
    import gymnasium as gym

    from bagbc.tasks import get_task

    out, _ = tiny_study
    seeds = [0, 1, 2, 3, 4, 5]
    r = run_cli("eval", str(out / "arms" / "drawer" / "single-s0"), "--split", "val", "--episodes", str(len(seeds)),
                "--objects", "2", "--max-steps", "2", "--out", str(tmp_path / "ev"))
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert not res["balanced"] and res["objects"] == 2
    first = list(get_task("BagbcOpenDrawer-v1").objects("val")[:2])
    env = gym.make("BagbcOpenDrawer-v1", obs_mode="none", sim_backend="cpu", object_ids=first)
    want = []
    for e in res["episodes"]:
        env.reset(seed=e["seed"])
        want.append(env.unwrapped.bagbc_object_id[0])
    env.close()
    assert [e["object"] for e in res["episodes"]] == want
    assert set(want) <= {f"drawer-{i}" for i in first} and len(set(want)) == 2


def test_a_rerun_reuses_every_stage_and_the_page_regenerates_identically(tiny_study, tmp_path):
    out, _ = tiny_study
    before = (out / "study.json").read_text()
    r = run_cli("study", "run", str(TINY), "--out", str(out))
    assert r.returncode == 0, r.stderr
    log = r.stdout + r.stderr
    assert " ...\n" not in log.replace("reusing", "")  # no stage ran again
    assert log.count("reusing the finished stage") >= 2 + 4 + 4 + 4
    page = tmp_path / "page.md"
    r = run_cli("study", "report", str(out), "--page", str(page))
    assert r.returncode == 0, r.stderr
    text = page.read_text()
    assert "bag3 − single, val objects of drawer" in text and "| drawer-2002 |" in text
    assert json.loads((out / "study.json").read_text())["tasks"] == json.loads(before)["tasks"]
    # from a copy of the record alone (study-config.json, study.json), the same page
    rec = tmp_path / "record"
    rec.mkdir()
    for f in ("study-config.json", "study.json"):
        shutil.copy(out / f, rec / f)
    r = run_cli("study", "report", str(rec), "--page", str(tmp_path / "again.md"))
    assert r.returncode == 0 and (tmp_path / "again.md").read_text() == text


def test_a_record_keeps_finished_seeds_for_a_later_sitting_without_the_working_folder(tiny_study, tmp_path):
    out, _ = tiny_study
    record = tmp_path / "record"
    r = run_cli("study", "run", str(TINY), "--out", str(out), "--record", str(record))
    assert r.returncode == 0, r.stderr
    rec = json.loads((record / "study.json").read_text())
    assert rec["tasks"] == json.loads((out / "study.json").read_text())["tasks"]
    assert len(rec["data"]["drawer"]) == 64 and (record / "timings.jsonl").exists()
    eps = rec["episodes"]["drawer"]["bag3"]["val"]["0"]
    assert len(eps) == 6 and {"seed", "object", "success", "length", "spread"} <= set(eps[0])
    assert set(eps[0]["spread"]) >= {"max", "mean", "first"}  # a summary, not every step
    r = run_cli("study", "run", str(TINY), "--plan", "--record", str(record), "--out", str(tmp_path / "gone"))
    said = " ".join((r.stdout + r.stderr).split())  # the console wraps its lines
    assert r.returncode == 0 and "left: 0 members to train" in said and " 0 episodes to evaluate" in said, said
    # a later sitting, its working folder gone: every seed is taken from the record, nothing runs
    r = run_cli("study", "run", str(TINY), "--out", str(tmp_path / "new"), "--record", str(record))
    assert r.returncode == 0, r.stderr
    log = r.stdout + r.stderr
    assert log.count("taken from") == 2 and " ...\n" not in log and not (tmp_path / "new" / "data").exists()
    assert json.loads((tmp_path / "new" / "study.json").read_text())["tasks"] == rec["tasks"]
    r = run_cli("study", "report", str(record), "--page", str(tmp_path / "p.md"))
    assert r.returncode == 0 and "bag3 − single" in (tmp_path / "p.md").read_text()
    # a seed partly recorded: its pools train again, and only the arm the record lacks is evaluated
    def drop_single_seed1():
        rec = json.loads((record / "study.json").read_text())
        del rec["episodes"]["drawer"]["single"]["val"]["1"]
        return rec

    (record / "study.json").write_text(json.dumps(drop_single_seed1()))
    r = run_cli("study", "run", str(TINY), "--plan", "--record", str(record), "--out", str(tmp_path / "gone"))
    said = " ".join((r.stdout + r.stderr).split())
    assert "left: 2 members to train" in said and "6 episodes to evaluate" in said.split("left:")[1], said  # plain's 2
    r = run_cli("study", "run", str(TINY), "--out", str(tmp_path / "third"), "--record", str(record))
    assert r.returncode == 0, r.stderr
    log = r.stdout + r.stderr
    assert "eval drawer single-s1 val ..." in log and "eval drawer bag3-s1" not in log and "eval drawer single-s0" not in log
    assert "train drawer plain-s1 ..." in log and "train drawer bag-s1" not in log  # only the pool still needed
    again = json.loads((record / "study.json").read_text())
    assert again["episodes"]["drawer"]["single"]["val"]["1"] == rec["episodes"]["drawer"]["single"]["val"]["1"]
    # and a seed still to run must train on the data the recorded ones were trained on
    rec = drop_single_seed1()
    rec["data"]["drawer"] = "0" * 64
    (record / "study.json").write_text(json.dumps(rec))
    r = run_cli("study", "run", str(TINY), "--out", str(tmp_path / "third"), "--record", str(record))
    assert r.returncode == 2 and "not the data the seeds" in r.stderr and "Traceback" not in r.stderr, r.stderr
    # and a record of another config is refused
    cfg = yaml.safe_load(TINY.read_text())
    cfg["seeds"] = [0]
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(cfg))
    r = run_cli("study", "run", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "o"), "--record", str(record))
    assert r.returncode == 2 and "another config" in r.stderr, r.stderr


def test_a_study_refuses_bad_configs_and_another_study_in_its_folder(tiny_study, tmp_path):
    out, _ = tiny_study
    cfg = yaml.safe_load(TINY.read_text())

    def fails(change, needle, where=None):
        c = json.loads(json.dumps(cfg))
        change(c)
        path = tmp_path / "s.yaml"
        path.write_text(yaml.safe_dump(c))
        r = run_cli("study", "run", str(path), "--out", str(where or tmp_path / "o"))
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr

    fails(lambda c: c["arms"].append({"name": "big", "pool": "bag", "members": 9}), "which trains 3")
    fails(lambda c: c["arms"].append({"name": "x", "pool": "nope", "members": 1}), "unknown pool")
    fails(lambda c: c.update(primary={"task": "drawer", "arm": "bag3", "reference": "single", "split": "test"}),
          "not evaluated")
    fails(lambda c: c["recipe"].update(steps="many"), "expected int")
    fails(lambda c: c.update(colour="red"), "unknown field")
    fails(lambda c: c["arms"][0].update(name=".."), "cannot name a folder")
    fails(lambda c: c["recipe"].update(steps=5), "another config", where=out)
    fails(lambda c: c.update(tasks=["PushCube-v1"]), "has no object splits")  # its start states are split all
    fails(lambda c: c["evaluation"].update(splits=["all"], episodes_per_object={"all": 2}), "has object splits")
    fails(lambda c: c.update(tasks=["NoSuchTask-v1"]), "unknown task")
    assert not (tmp_path / "o").exists()


def test_a_task_without_objects_runs_as_a_study_on_its_start_states(tmp_path):
    """A ManiSkill3 task (PushCube: motion-planned demonstrations converted to the demo's control
    mode) runs as a study: its episodes' start states are the units the tables resample."""
    cfg = yaml.safe_load(TINY.read_text())
    cfg.update(name="tiny-pushcube", tasks=["PushCube-v1"],
               primary={"task": "PushCube-v1", "arm": "bag3", "reference": "single", "split": "all"})
    cfg["data"].update(control_mode="pd_ee_delta_pos", frame="world")
    cfg["evaluation"] = {"splits": ["all"], "episodes_per_object": {"all": 3}, "max_steps": 3}
    path = tmp_path / "push.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "push"
    r = run_cli("study", "run", str(path), "--out", str(out))
    assert r.returncode == 0, r.stderr
    manifest = json.loads((out / "data" / "PushCube-v1" / "manifest.json").read_text())
    assert manifest["control_mode"] == "pd_ee_delta_pos"
    study = json.loads((out / "study.json").read_text())
    eps = study["episodes"]["PushCube-v1"]["single"]["all"]["0"]
    assert [e["object"] for e in eps] == [f"start {e['seed']}" for e in eps] and len({e["seed"] for e in eps}) == 3
    assert study["tasks"]["PushCube-v1"]["arms"]["bag3"]["all"]["objects"] == 3 and study["primary"]["value"] is not None
    text = run_page(out, tmp_path)
    assert "## PushCube-v1, start states" in text and "success per object" not in text


def test_the_pages_answer_follows_the_paired_interval():
    from bagbc.report.page import answer

    ep = {"arm": "bag5", "reference": "single", "split": "test", "task": "drawer"}
    assert "more often" in answer({"ci95": [0.01, 0.2]}, ep)
    assert "less often" in answer({"ci95": [-0.2, -0.01]}, ep)
    text = answer({"ci95": [-0.1, 0.05]}, ep)
    assert "no difference" in text and "-0.100 to +0.050" in text and "a gain above +0.050 is ruled out" in text


def test_what_more_members_add_is_each_arm_against_its_own_pools_one_member_arm():
    from bagbc.experiments.config import Arm, Endpoint, Pool, StudyConfig, check_study
    from bagbc.experiments.tables import one_member_arms, tabulate
    from bagbc.report.page import study_page

    arms = [Arm("single", "plain", 1), Arm("bag1", "bag", 1), Arm("bag1-mc", "bag", 1, dropout_samples=4),
            Arm("bag3", "bag", 3), Arm("deep3", "deep", 3)]
    cfg = StudyConfig(name="s", question="q", tasks=["drawer"], seeds=[0, 1], arms=arms,
                      pools=[Pool("plain", 1, bootstrap=False), Pool("bag", 3), Pool("deep", 3, bootstrap=False)],
                      primary=Endpoint("drawer", "bag3", "single", "val"))
    check_study(cfg)
    assert one_member_arms(cfg) == {"bag3": "bag1"}  # deep has no one-member arm; a dropout arm is no member
    rng = __import__("random").Random(0)

    def episodes(won):  # 4 objects x 3 episodes, the same objects for every arm and seed
        return [{"seed": i, "object": f"o{i % 4}", "success": w, "length": 5} for i, w in enumerate(won)]

    base = {s: [rng.random() < 0.5 for _ in range(12)] for s in ("0", "1")}
    outcomes = {"drawer": {a: {"val": {s: episodes(w) for s, w in base.items()}} for a in ("single", "bag1")}}
    outcomes["drawer"]["bag3"] = {"val": {s: episodes([True] * 12) for s in base}}  # wins every episode
    study = tabulate(cfg, outcomes, {})
    d = study["tasks"]["drawer"]["vs_one_member"]["bag3"]
    gain = 1 - sum(map(sum, base.values())) / 24
    assert d["of"] == "bag1" and abs(d["splits"]["val"]["paired"]["value"] - gain) < 1e-9
    assert d["splits"]["val"]["counts"]["only_b"] == 0  # bag1 never wins where bag3 fails
    text = study_page(study)
    assert "### drawer: what more members add" in text and "| val | bag3 − bag1 | 2 |" in text
    # seed s of every pool shares its initialisation and batch order: resampled once for both arms
    # (bag3 − bag1, an arm of the reference's own pool, and another pool's: identical outcomes differ by 0)
    assert "once for both" in d["splits"]["val"]["paired"]["method"]
    cfg.arms.append(Arm("single-mc", "plain", 1, dropout_samples=4))
    outcomes["drawer"]["single-mc"] = outcomes["drawer"]["single"]
    vs = tabulate(cfg, outcomes, {})["tasks"]["drawer"]["vs_reference"]
    assert vs["single-mc"]["val"]["paired"]["ci95"] == [0.0, 0.0]
    assert vs["bag1"]["val"]["paired"]["ci95"] == [0.0, 0.0] and "once for both" in vs["bag1"]["val"]["paired"]["method"]


def test_where_the_ensemble_helps_gathers_every_arm_against_the_reference_and_reads_the_line():
    from bagbc.experiments.config import Arm, Endpoint, Pool, Selection, StudyConfig, check_study
    from bagbc.experiments.tables import tabulate
    from bagbc.report.page import study_page

    arms = [Arm("single", "plain", 1), Arm("bag1", "bag", 1), Arm("bag3", "bag", 3),
            Arm("single-mc", "plain", 1, dropout_samples=4)]
    cfg = StudyConfig(name="s", question="q", tasks=["drawer"], seeds=[0, 1], arms=arms,
                      pools=[Pool("plain", 1, bootstrap=False), Pool("bag", 3)],
                      selections=[Selection("bag-tuned", ["bag1", "bag3"], "val")],
                      primary=Endpoint("drawer", "bag3", "single", "val"))
    check_study(cfg)
    rng = __import__("random").Random(1)

    def episodes(won):  # 4 objects x 3 episodes, the same objects for every arm and seed
        return [{"seed": i, "object": f"o{i % 4}", "success": w, "length": 5} for i, w in enumerate(won)]

    base = {s: [rng.random() < 0.4 for _ in range(12)] for s in ("0", "1")}
    outcomes = {"drawer": {a: {"val": {s: episodes(w) for s, w in base.items()}} for a in ("single", "bag1", "single-mc")}}
    outcomes["drawer"]["bag3"] = {"val": {s: episodes([True] * 12) for s in base}}  # wins every episode
    text = study_page(tabulate(cfg, outcomes, {}))
    part = text[text.index("## Where the ensemble helps"):text.index("## drawer, val objects")]
    assert "| drawer | val | bag1 | 1 | ✓ / ✓ |" in part and "holds 0" in part
    assert "| drawer | val | bag3 | 3 | ✓ / ✓ |" in part and "above 0" in part
    # the selection's winner is shown once, the dropout arm (the same weights) and the reference not at all
    assert "bag-tuned" not in part and "single-mc" not in part and "| single |" not in part
    assert "of these 2 intervals, 1 lies above 0 (drawer val: bag3), none below" in part
    assert "about 0.1 of 2 would lie on each side by chance alone" in part  # 2.5% a side at 95%, no correction
    outcomes["drawer"]["bag3"] = outcomes["drawer"]["bag1"]
    part = study_page(tabulate(cfg, outcomes, {}))
    assert "none lies above 0, none below: on this benchmark no setting measured here is shown" in part


def test_a_study_with_seeds_still_to_run_gives_no_answer(tiny_study):
    from bagbc.report.page import study_page

    out, _ = tiny_study
    study = json.loads((out / "study.json").read_text())
    assert "**Answer:**" in study_page(study) and "Interim" not in study_page(study)
    study["primary"]["seeds"] = [[0], [0]]
    text = study_page(study)
    assert "**Interim, not the answer:** 1 of the 2 declared training seeds are in" in text and "**Answer:**" not in text


def test_a_joined_task_trains_one_learner_on_both_and_a_student_learns_its_ensemble(tmp_path):
    """tasks: [door+drawer] is one multi-task learner evaluated on each task; a pool with
    distill_from is a student of another pool's run, trained after it on the same data."""
    cfg = yaml.safe_load(TINY.read_text())
    cfg.update(tasks=["door+drawer"], seeds=[0],
               pools=[{"name": "bag", "members": 2, "bootstrap": True, "feature_diversity": True},
                      {"name": "student", "members": 1, "bootstrap": False, "feature_diversity": False,
                       "distill_from": "bag"}],
               arms=[{"name": "bag2", "pool": "bag", "members": 2}, {"name": "student", "pool": "student", "members": 1}],
               primary={"task": "drawer in door+drawer", "arm": "student", "reference": "bag2", "split": "val"})
    cfg["evaluation"]["episodes_per_object"] = {"val": 1}
    path, out = tmp_path / "join.yaml", tmp_path / "join"
    path.write_text(yaml.safe_dump(cfg))
    r = run_cli("study", "run", str(path), "--out", str(out))
    assert r.returncode == 0, r.stderr
    log = r.stdout + r.stderr
    assert log.index("train door+drawer bag-s0 ...") < log.index("train door+drawer student-s0 ...")
    bag = json.loads((out / "runs/door+drawer/bag-s0/run.json").read_text())["config"]
    assert sorted(Path(d).name for d in bag["data"]) == ["BagbcOpenDoor-v1", "BagbcOpenDrawer-v1"]
    student = json.loads((out / "runs/door+drawer/student-s0/run.json").read_text())["config"]
    assert Path(student["teacher"]) == (out / "runs/door+drawer/bag-s0/model").resolve()
    assert student["members"] == 1 and student["data"] == bag["data"]
    from bagbc.experiments.config import study_from_dict
    from bagbc.experiments.runner import student_config

    dagger = json.loads(json.dumps(cfg))  # a student pool's DAgger reaches its distillation as declared
    dagger["pools"][1].update(dagger_episodes=3, dagger_rounds=2)
    sc = study_from_dict(dagger)
    tc = student_config(sc, sc.pool("student"), out / "runs/door+drawer/bag-s0", [Path(d) for d in bag["data"]],
                        tmp_path / "dagger-student", 0)
    assert (tc.distill.dagger_episodes, tc.distill.dagger_rounds) == (3, 2)
    study = json.loads((out / "study.json").read_text())
    assert set(study["tasks"]) == {"door in door+drawer", "drawer in door+drawer"}
    for label, obj in (("door in door+drawer", "door-2000"), ("drawer in door+drawer", "drawer-2000")):
        assert set(study["tasks"][label]["arms"]) == {"bag2", "student"}
        assert obj in study["tasks"][label]["arms"]["student"]["val"]["per_object"]
    assert study["primary"]["task"] == "drawer in door+drawer"
    evals = sorted(p.parent.name.split("-val-")[0] for p in (out / "arms/door+drawer/student-s0/eval").glob("*/results.json"))
    assert evals == ["BagbcOpenDoor-v1", "BagbcOpenDrawer-v1"]  # one evaluation per task
    # the plan counts the join's training once and its evaluation on both tasks
    r = run_cli("study", "run", str(path), "--plan")
    said = " ".join((r.stdout + r.stderr).split())  # 2 arms x 2 tasks x 3 objects; the console wraps its lines
    assert r.returncode == 0 and "3 members to train" in said and "12 episodes to evaluate" in said, said
    # a student of a student, or of a pool the study lacks, is refused before anything runs
    for teacher in ("student", "nope"):
        bad = json.loads(json.dumps(cfg))
        bad["pools"].append({"name": "s2", "members": 1, "distill_from": teacher})
        path.write_text(yaml.safe_dump(bad))
        r = run_cli("study", "run", str(path), "--out", str(tmp_path / "o"))
        assert r.returncode == 2 and "no student itself" in r.stderr and "Traceback" not in r.stderr, r.stderr
    for pool in ({"dagger_rounds": 2, "dagger_episodes": 0}, {"dagger_rounds": 0}):  # rounds without episodes
        bad = json.loads(json.dumps(cfg))
        bad["pools"][1].update(pool)
        path.write_text(yaml.safe_dump(bad))
        r = run_cli("study", "run", str(path), "--out", str(tmp_path / "o"))
        assert r.returncode == 2 and "dagger_rounds must be >= 1" in r.stderr, r.stderr
    bad = json.loads(json.dumps(cfg))
    bad["tasks"] = ["drawer+drawer"]
    path.write_text(yaml.safe_dump(bad))
    r = run_cli("study", "run", str(path), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "joins a task with itself" in r.stderr, r.stderr


def test_every_shipped_study_config_reads():
    """Each config under experiments/ is a valid study (a comment line that lost its '#' is not)."""
    from bagbc.experiments.config import load_study

    configs = sorted(TINY.parent.glob("*.yaml"))
    assert len(configs) >= 5
    for path in configs:
        cfg = load_study(path)
        assert cfg.name and cfg.arms and cfg.primary, path


def test_a_study_grows_by_arms_and_endpoints_and_keeps_what_it_finished(tiny_study, tmp_path):
    out, _ = tiny_study
    grown_out = tmp_path / "grown"
    shutil.copytree(out, grown_out)
    cfg = yaml.safe_load(TINY.read_text())
    cfg["arms"].append({"name": "bag1", "pool": "bag", "members": 1})  # drawn from a trained pool
    cfg["arms"].append({"name": "single-mc", "pool": "plain", "members": 1, "dropout_samples": 3, "splits": ["val"]})
    cfg["secondary"] = [{"task": "drawer", "arm": "bag1", "reference": "single", "split": "val"}]
    cfg["amendments"] = ["day 2, seed 0 recorded: bag1, single-mc and the secondary endpoint"]
    path = tmp_path / "grown.yaml"
    path.write_text(yaml.safe_dump(cfg))
    # --arms: this run evaluates bag1 alone; single-mc waits for the next run
    r = run_cli("study", "run", str(path), "--out", str(grown_out), "--arms", "bag1")
    assert r.returncode == 0, r.stderr
    log = r.stdout + r.stderr
    ran = [line for line in log.splitlines() if line.endswith(" ...")]
    assert "the study grows" in log and "eval drawer bag1-s0 val ..." in " ".join(ran)
    assert ran and all("bag1" in line for line in ran), ran  # only the new arm asked for ran
    partial = json.loads((grown_out / "study.json").read_text())
    # the arms left alone keep their finished evaluations in the tables; single-mc has none yet
    assert set(partial["tasks"]["drawer"]["arms"]) == {"single", "bag3", "bag1"}
    assert partial["primary"]["value"] is not None and partial["secondary"][0]["value"] is not None
    r = run_cli("study", "run", str(path), "--out", str(grown_out))
    assert r.returncode == 0, r.stderr
    ran = [line for line in (r.stdout + r.stderr).splitlines() if line.endswith(" ...")]
    assert ran and all("single-mc" in line for line in ran), ran  # then only what was left
    study = json.loads((grown_out / "study.json").read_text())
    assert study["tasks"]["drawer"]["arms"]["bag3"] == json.loads((out / "study.json").read_text())["tasks"][
        "drawer"]["arms"]["bag3"]
    # passes with dropout on measure the learner's own spread and leave its actions alone
    arms = study["tasks"]["drawer"]["arms"]
    assert arms["single-mc"]["val"]["outcomes"] == arms["single"]["val"]["outcomes"]
    assert arms["single-mc"]["val"]["mean_length"] == arms["single"]["val"]["mean_length"]
    eps = study["episodes"]["drawer"]["single-mc"]["val"]["0"]
    assert all(e["dropout"]["max"] > 0 for e in eps) and "dropout" not in study["episodes"]["drawer"]["single"]["val"]["0"][0]
    sec = study["secondary"][0]
    assert (sec["arm"], sec["reference"]) == ("bag1", "single") and sec["value"] is not None
    page = run_page(grown_out, tmp_path)
    assert "Secondary endpoints (declared before they ran; exploratory)" in page
    assert "- day 2, seed 0 recorded: bag1, single-mc and the secondary endpoint" in page  # the amendment, printed
    # growing means adding after what was declared: an amendment rewritten, or an old arm changed, is refused
    cfg["amendments"] = ["day 2: nothing"]
    path.write_text(yaml.safe_dump(cfg))
    r = run_cli("study", "run", str(path), "--out", str(grown_out))
    assert r.returncode == 2 and "differing: amendments" in r.stderr and "Traceback" not in r.stderr, r.stderr
    cfg["amendments"] = [7]
    path.write_text(yaml.safe_dump(cfg))
    r = run_cli("study", "run", str(path), "--out", str(grown_out))
    assert r.returncode == 2 and "expected a list of str" in r.stderr and "Traceback" not in r.stderr, r.stderr
    del cfg["amendments"]
    cfg["arms"][0]["members"] = 2
    path.write_text(yaml.safe_dump(cfg))
    r = run_cli("study", "run", str(path), "--out", str(grown_out))
    assert r.returncode == 2 and "differing: arms, amendments" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_study_of_another_studys_pools_takes_its_evaluations_of_the_same_weights(tiny_study, tmp_path):
    out, _ = tiny_study
    cfg = yaml.safe_load(TINY.read_text())
    cfg["name"] = "tiny-reuse"
    for pool in cfg["pools"]:
        pool["trained"] = str(out / "runs" / "{task}" / (pool["name"] + "-s{seed}"))
    cfg["arms"].append({"name": "bag1", "pool": "bag", "members": 1})  # not evaluated there
    cfg["evaluation"]["reuse"] = [str(out)]
    path = tmp_path / "reuse.yaml"
    path.write_text(yaml.safe_dump(cfg))
    r = run_cli("study", "run", str(path), "--out", str(tmp_path / "reuse"))
    assert r.returncode == 0, r.stderr
    log = r.stdout + r.stderr
    ran = [line for line in log.splitlines() if line.endswith(" ...")]
    evals = [line for line in ran if "] eval " in line]
    assert evals and all("bag1" in line for line in evals), evals  # only the arm the other study lacks
    assert "eval drawer bag3-s1 val: taken from" in log and "] train " not in " ".join(ran)
    mine = json.loads((tmp_path / "reuse" / "study.json").read_text())["tasks"]["drawer"]["arms"]
    theirs = json.loads((out / "study.json").read_text())["tasks"]["drawer"]["arms"]
    assert mine["bag3"] == theirs["bag3"] and mine["single"] == theirs["single"]
    copied = json.loads(next((tmp_path / "reuse/arms/drawer/bag3-s0/eval").glob("*/results.json")).read_text())
    assert copied["taken_from"].startswith(str(out / "arms" / "drawer" / "bag3-s0"))
    # other weights, other settings or other envs are not taken
    from bagbc.evaluate.results import find_elsewhere, result_settings

    name, want = copied["taken_from"].split("/")[-2], result_settings(copied)
    assert find_elsewhere([out], name, want, copied["model_sha256"], copied["num_envs"])[0] == Path(copied["taken_from"])
    assert find_elsewhere([out], name, want, "0" * 64, copied["num_envs"]) is None
    assert find_elsewhere([out], name, {**want, "max_steps": 4}, copied["model_sha256"], copied["num_envs"]) is None
    assert find_elsewhere([out], name, want, copied["model_sha256"], copied["num_envs"] + 1) is None
    cfg["evaluation"]["reuse"] = [str(tmp_path / "nowhere")]
    path.write_text(yaml.safe_dump(cfg))
    r = run_cli("study", "run", str(path), "--out", str(tmp_path / "reuse"))
    assert r.returncode == 2 and "evaluation.reuse:" in r.stderr and "Traceback" not in r.stderr, r.stderr


def run_page(out: Path, tmp: Path) -> str:
    r = run_cli("study", "report", str(out), "--page", str(tmp / "page.md"))
    assert r.returncode == 0, r.stderr
    return (tmp / "page.md").read_text()


def test_a_selection_chooses_on_validation_and_only_its_winner_meets_the_test_objects(tmp_path):
    cfg = yaml.safe_load(TINY.read_text())
    cfg["name"] = "tiny-selection"
    cfg["pools"] = [{"name": "plain", "members": 1, "bootstrap": False, "feature_diversity": False},
                    {"name": "plain8", "members": 1, "bootstrap": False, "feature_diversity": False, "steps": 8},
                    {"name": "bag", "members": 2}]
    cfg["arms"] = [{"name": "single", "pool": "plain", "members": 1}, {"name": "single8", "pool": "plain8", "members": 1},
                   {"name": "bag2", "pool": "bag", "members": 2}]
    cfg["selections"] = [{"name": "best", "candidates": ["single", "single8"]}]
    cfg["primary"] = {"task": "drawer", "arm": "best", "reference": "bag2", "split": "test"}
    cfg["evaluation"] = {"splits": ["val", "test"], "episodes_per_object": {"val": 2, "test": 1},
                         "objects": {"val": 3, "test": 2}, "max_steps": 3}
    path = tmp_path / "sel.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "sel"
    r = run_cli("study", "run", str(path), "--out", str(out))
    assert r.returncode == 0, r.stderr
    log = r.stdout + r.stderr
    t = json.loads((out / "study.json").read_text())["tasks"]["drawer"]
    val = {c: t["arms"][c]["val"]["success"]["value"] for c in ("single", "single8")}
    won = "single8" if val["single8"] > val["single"] else "single"
    lost = ({"single", "single8"} - {won}).pop()
    assert t["selections"]["best"]["chosen"] == won and t["selections"]["best"]["candidates"] == val
    # every candidate ran on val for every seed before the winner met test; the loser never did
    assert max(log.index(f"eval drawer {c}-s{s} val ...") for c in val for s in (0, 1)) < \
        log.index(f"eval drawer {won}-s0 test ...")
    assert f"{lost}-s0 test" not in log and "test" not in t["arms"][lost] and "test" in t["arms"]["bag2"]
    assert t["arms"]["best"]["test"] == t["arms"][won]["test"]
    p = json.loads((out / "study.json").read_text())["primary"]
    assert (p["arm"], p["reference"], p["split"]) == ("best", "bag2", "test") and p["value"] is not None
    text = run_page(out, tmp_path)
    assert f"| best (= {won}) |" in text and "recipes chosen on validation objects" in text
    # test objects choose nothing: a selection on test is refused
    cfg["selections"][0]["split"] = "test"
    path.write_text(yaml.safe_dump(cfg))
    r = run_cli("study", "run", str(path), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "test objects choose nothing" in r.stderr, r.stderr


def test_the_primary_endpoints_arms_run_first_and_an_endpoints_arm_runs_on_every_split():
    from bagbc.experiments.config import Arm, Endpoint, Pool, Selection, StudyConfig, check_study
    from bagbc.experiments.runner import wanted

    cfg = StudyConfig(name="s", question="q", tasks=["drawer"], seeds=[0], primary=Endpoint("drawer", "ens", "one"),
                      pools=[Pool("p", 5)], arms=[Arm(n, "p", m) for n, m in (("one", 1), ("a3", 3), ("a5", 5), ("x", 2))],
                      selections=[Selection("ens", ["a3", "a5"])], secondary=[Endpoint("drawer", "x", "one", "val")])
    check_study(cfg)
    splits = cfg.evaluation.splits  # train, val, test
    first = wanted(cfg, {}, "drawer", first=True)
    assert first == {("drawer", "one", s) for s in splits} | {("drawer", "a3", "val"), ("drawer", "a5", "val")}
    assert wanted(cfg, {}, "drawer") == first | {("drawer", "x", s) for s in splits}  # x: named by an endpoint


def test_a_selection_on_some_seeds_leaves_the_others_to_its_winner_and_the_plan_counts_steps(tmp_path):
    from bagbc.experiments.config import Arm, Endpoint, Pool, Selection, StudyConfig, check_study
    from bagbc.experiments.runner import plan, wanted

    pools = [Pool("p", 1), Pool("long", 1, steps=5000), Pool("ref", 1)]
    arms = [Arm("a", "p", 1), Arm("b", "long", 1), Arm("r", "ref", 1)]
    cfg = StudyConfig(name="s", question="q", tasks=["drawer"], seeds=[0, 1], pools=pools, arms=arms,
                      primary=Endpoint("drawer", "best", "r"), selections=[Selection("best", ["a", "b"], seeds=[0])])
    check_study(cfg)
    assert {arm for _, arm, _ in wanted(cfg, {}, "drawer", seed=0)} == {"a", "b", "r"}
    assert {arm for _, arm, _ in wanted(cfg, {}, "drawer", seed=1)} == {"r"}  # the winner is not known yet
    assert ("drawer", "b", "test") in wanted(cfg, {}, "drawer", seed=1, win={"best": "b"})
    # costed at the costliest candidate winning: b trains on both seeds at twice the steps, a on seed 0
    c = plan(cfg, member_minutes=60.0, episode_seconds=1.0)
    assert c["members"] == 5 and c["train_hours"] == 1 + 2 * 2 + 2  # a: 1, b: 2 x 2, r: 2 (hours)
    assert c["winners"] == {"best": {"drawer": ("b", False)}}
    # once the record's search has chosen (a: 2 of 2 validation objects, b: 0), it is costed as chosen:
    # a for its test split on seed 0 and both splits on seed 1, b no more, r on both seeds
    eps = lambda ok: [{"seed": i, "object": f"o{i}", "success": ok, "length": 5} for i in range(2)]  # noqa: E731
    (tmp_path / "study.json").write_text(json.dumps({"config": cfg.to_dict(), "episodes": {"drawer": {
        "a": {"val": {"0": eps(True)}}, "b": {"val": {"0": eps(False)}}}}}))
    c = plan(cfg, member_minutes=60.0, episode_seconds=1.0, record=tmp_path)
    assert c["winners"] == {"best": {"drawer": ("a", True)}} and c["train_hours"] == 2 + 2
    # --arms: a selection stands for its candidates; the plan and the evaluations are of those alone
    only = cfg.only(["best"])
    assert only == {"a", "b"} and cfg.only([]) is None
    assert {arm for _, arm, _ in wanted(cfg, {}, "drawer", seed=0, only=cfg.only(["r"]))} == {"r"}
    assert plan(cfg, member_minutes=60.0, episode_seconds=1.0, only=only)["train_hours"] == 1 + 2 * 2
    with pytest.raises(UserError, match="no such arm or selection"):
        cfg.only(["nope"])
    bad = StudyConfig(**{**cfg.__dict__, "selections": [Selection("best", ["a", "b"], seeds=[7])]})
    with pytest.raises(Exception, match="some of the study's"):
        check_study(bad)


def test_the_plan_prices_each_pool_and_task_at_the_study_s_own_stage_times(tmp_path):
    from bagbc.experiments.config import Arm, Endpoint, Evaluation, Pool, StudyConfig, check_study
    from bagbc.experiments.runner import PLAN_RATES, measured_rates, plan

    pools = [Pool("one", 1), Pool("five", 5, steps=1250)]
    arms = [Arm("a", "one", 1), Arm("b", "five", 5)]
    ev = Evaluation(splits=["val"], episodes_per_object={"val": 2}, objects={"val": 3}, num_envs=1)
    cfg = StudyConfig(name="s", question="q", tasks=["drawer"], seeds=[0, 1], pools=pools, arms=arms,
                      primary=Endpoint("drawer", "b", "a", split="val"), evaluation=ev)
    check_study(cfg)
    rows = [{"stage": "train drawer one-s0", "seconds": 600.0},  # 1 member at 2500 x 128: 10 min
            {"stage": "train drawer five-s0", "seconds": 750.0},  # 5 members at half the steps: 5 min per 2500 x 128
            {"stage": "eval drawer a-s0 val", "seconds": 60.0},  # 3 objects x 2 episodes
            {"stage": "eval drawer b-s0 val", "seconds": 120.0},
            {"stage": "assemble drawer b-s0", "seconds": 1.0}]
    log, one = tmp_path / "timings.jsonl", tmp_path / "one.jsonl"
    log.write_text("\n".join(json.dumps(r) for r in rows + rows[:1]) + "\nnot json\n")  # a repeated line counts once
    one.write_text(json.dumps(rows[0]) + "\n")
    rates = measured_rates(cfg, log)
    assert rates["member_minutes"] == {"one": pytest.approx(10.0), "five": pytest.approx(5.0)}
    assert rates["episode_seconds"] == {"drawer": pytest.approx(15.0)}  # 180 s over 12 episodes
    # two seeds, each: one (1 x 10 min) and five (5 members x half the steps x 5 min); 12 episodes x 15 s
    c = plan(cfg, logs=[log])
    assert c["rates"] == "measured" and c["train_hours"] == pytest.approx(2 * (10 + 12.5) / 60)
    assert c["eval_hours"] == pytest.approx(2 * 12 * 15 / 3600)
    assert plan(cfg, 60.0, 1.0, logs=[log])["train_hours"] == pytest.approx(2 * (1 + 2.5))  # given rates win
    d = plan(cfg, logs=[tmp_path / "none.jsonl"])
    assert d["rates"] == "default" and d["eval_hours"] == pytest.approx(24 * PLAN_RATES["episode_seconds"] / 3600)
    # a pool not timed yet is priced at the mean of the measured ones
    assert plan(cfg, logs=[one])["train_hours"] == pytest.approx(2 * (10 + 2.5 * 10) / 60)
    # a DAgger student not timed yet: its teacher, itself at the mean rate, and 4 x 2 rollouts at 15 s
    student = Pool("student", 1, distill_from="five", dagger_episodes=4, dagger_rounds=2)
    taught = StudyConfig(name="s", question="q", tasks=["drawer"], seeds=[0, 1], pools=pools + [student],
                         arms=arms + [Arm("c", "student", 1)], primary=cfg.primary, evaluation=ev)
    check_study(taught)
    alone = plan(taught, logs=[log], only=frozenset({"c"}))
    assert alone["train_hours"] == pytest.approx(2 * (12.5 + 7.5 + 4 * 2 * 15 / 60) / 60)
    log.write_text(log.read_text() + json.dumps({"stage": "train drawer student-s0", "seconds": 300.0}) + "\n")
    timed = plan(taught, logs=[log], only=frozenset({"c"}))  # its own timing holds the rollouts
    assert timed["train_hours"] == pytest.approx(2 * (12.5 + 5.0) / 60)


def test_the_members_warning_is_set_against_the_dropout_baseline_on_the_same_objects():
    """A members' spread that ranks every failure first, against a dropout spread that ranks them
    at random: the record holds each length-free AUROC with its interval over objects and their
    difference (the two AUROCs' own difference), and the page prints them."""
    from bagbc.experiments.config import Arm, Endpoint, Pool, StudyConfig, check_study
    from bagbc.experiments.tables import tabulate
    from bagbc.report.page import study_page
    from bagbc.stats import auroc

    arms = [Arm("single", "plain", 1), Arm("single-mc", "plain", 1, dropout_samples=4), Arm("bag3", "bag", 3)]
    cfg = StudyConfig(name="s", question="q", tasks=["drawer"], seeds=[0, 1], arms=arms,
                      pools=[Pool("plain", 1, bootstrap=False), Pool("bag", 3)],
                      primary=Endpoint("drawer", "bag3", "single", "val"))
    check_study(cfg)
    rng = __import__("random").Random(1)
    summary = lambda first: {"max": first, "mean": first, "steps": 30, "horizon": 20, "first": first}  # noqa: E731

    def episodes(won, key, signal):  # 8 objects x 3 episodes
        return [{"seed": i, "object": f"o{i % 8}", "success": w, "length": 30,
                 key: summary((0.0 if w else 1.0) + rng.random() if signal else rng.random())} for i, w in enumerate(won)]

    won = {s: [rng.random() < 0.5 for _ in range(24)] for s in ("0", "1")}
    outcomes = {"drawer": {"single": {"val": {s: episodes(w, "spread", False) for s, w in won.items()}},
                           "single-mc": {"val": {s: episodes(w, "dropout", False) for s, w in won.items()}},
                           "bag3": {"val": {s: episodes(w, "spread", True) for s, w in won.items()}}}}
    for by in outcomes["drawer"]["single"]["val"].values():
        for e in by:
            e["spread"] = summary(0.0)  # one learner: no members' spread
    t = tabulate(cfg, outcomes, {})["tasks"]["drawer"]
    flat = lambda arm, key: [(e[key]["first"], not e["success"]) for s in ("0", "1")  # noqa: E731
                             for e in outcomes["drawer"][arm]["val"][s]]
    members, dropout = (auroc(*zip(*flat(a, k))) for a, k in (("bag3", "spread"), ("single-mc", "dropout")))
    w = t["arms"]["bag3"]["val"]["warning"]
    assert w["auroc_first_steps_spread"] == members == 1.0 and w["auroc_first_steps_ci95"] == [1.0, 1.0]
    assert w["auroc_first_steps_within_objects"]["value"] == 1.0  # each object's own failures ranked first too
    lo, hi = t["arms"]["single-mc"]["val"]["warning_dropout"]["auroc_first_steps_ci95"]
    assert lo < dropout < hi and hi - lo > 0.1
    d = t["warning_vs_baseline"]["val"]["bag3"]
    assert d["baseline"] == "single-mc" and d["value"] == pytest.approx(members - dropout)
    assert "single" not in t["warning_vs_baseline"]["val"]  # no members' spread: nothing to set against it
    text = study_page(tabulate(cfg, outcomes, {}))
    assert f"bag3's members − single-mc's dropout spread, first 20 steps: **{members - dropout:+.2f}**" in text
    assert "| 1.00 [1.00, 1.00] (48 episodes) | 1.00 [1.00, 1.00] |" in text  # pooled and within objects
    assert "**Read:** within objects, the spread warns of failure better than chance for val bag3 (members)" in text


def test_a_record_retabulated_gets_this_version_s_tables_from_its_own_episodes(tmp_path):
    """`bagbc study report REC --retabulate` recomputes every table from the episodes the record
    keeps (a record written by older statistics: here its tables spoilt) and writes them back; a
    record without episodes is refused in one line; `study run` refuses the flag."""
    from bagbc.experiments.config import Arm, Endpoint, Pool, StudyConfig
    from bagbc.experiments.tables import tabulate

    cfg = StudyConfig(name="s", question="q", tasks=["drawer"], seeds=[0, 1],
                      arms=[Arm("single", "plain", 1), Arm("bag3", "bag", 3)],
                      pools=[Pool("plain", 1, bootstrap=False), Pool("bag", 3)],
                      primary=Endpoint("drawer", "bag3", "single", "val"))
    rng = __import__("random").Random(2)
    outcomes = {"drawer": {a: {"val": {s: [{"seed": i, "object": f"o{i % 4}", "success": rng.random() < 0.5,
                                            "length": 5} for i in range(12)] for s in (0, 1)}} for a in ("single", "bag3")}}
    right = tabulate(cfg, outcomes, {})
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "study-config.json").write_text(json.dumps(cfg.to_dict()))
    stale = {**right, "primary": {**right["primary"], "ci95": [-9.0, 9.0]}, "tasks": {},
             "episodes": {t: {a: {sp: {str(s): e for s, e in by.items()} for sp, by in arms.items()}
                              for a, arms in x.items()} for t, x in outcomes.items()}}
    (rec / "study.json").write_text(json.dumps(stale))
    r = run_cli("study", "report", str(rec), "--retabulate", "--page", str(tmp_path / "p.md"))
    assert r.returncode == 0, r.stderr
    got = json.loads((rec / "study.json").read_text())
    assert got["primary"] == json.loads(json.dumps(right["primary"])) and got["tasks"] == json.loads(json.dumps(right["tasks"]))
    page = (tmp_path / "p.md").read_text()
    assert "tasks, primary changed" in " ".join((r.stdout + r.stderr).split()) and "[-9" not in page
    # what recomputed the tables stands beside the run's own provenance, on the page as in the record
    assert got["retabulated"]["command"] == f"bagbc study report {rec} --retabulate"
    assert f"tables computed again from the recorded episodes by `bagbc study report {rec} --retabulate`" in page
    del stale["episodes"]
    (rec / "study.json").write_text(json.dumps(stale))
    r = run_cli("study", "report", str(rec), "--retabulate")
    assert r.returncode == 2 and "keeps no episodes" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("study", "run", str(TINY), "--retabulate")
    assert r.returncode == 2 and "belong to `bagbc study report`" in r.stderr
