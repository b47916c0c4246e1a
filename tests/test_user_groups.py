"""Masks from the command line or a YAML file (issue 14): convert, inspect, train and evaluate with them."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import TINY_MODEL, run_cli
from test_bad_input import _assert_clean_failure

from bagbc.errors import UserError
from bagbc.registry import user_groups
from bagbc.sim.groups import GroupSpec
from bagbc.sim.usergroups import load_groups_file, parse_group_args
from bagbc.tasks import get_task

BASE = GroupSpec(("x",), (("x",),), drop=("ground",), ground_z=0.002)


@pytest.fixture(scope="module")
def cube_robot(pick_raw, tmp_path_factory):
    """PickCube's first two demonstrations with the masks cube and robot from a YAML file."""
    base = tmp_path_factory.mktemp("usergroups")
    masks = base / "masks.yaml"
    masks.write_text("env: PickCube-v1\ngroups:\n  cube: cube\n  robot: '@robot'\n")
    out = base / "ds"
    r = run_cli("convert", str(pick_raw), "--out", str(out), "--groups-file", str(masks), "--max-episodes", "2")
    assert r.returncode == 0, r.stderr
    return out


def test_the_user_groups_replace_the_declared_ones_only_while_in_force():
    mine = GroupSpec(("cube",), (("cube",),))
    assert get_task("PickCube-v1").groups.names == ("cube", "goal", "robot")
    with user_groups("PickCube-v1", mine):
        assert get_task("PickCube-v1").groups == mine and get_task("PickCube-v1").expert is not None
        assert get_task("PushCube-v1").groups.names == ("cube", "goal", "robot")
    assert get_task("PickCube-v1").groups.names == ("cube", "goal", "robot")


def test_the_syntax(tmp_path):
    spec = parse_group_args(["handle=link_*handle*", "robot=@robot, camera_link", "rest=*"], BASE)
    assert spec.names == ("handle", "robot", "rest") and spec.patterns[1] == ("@robot", "camera_link")
    assert (spec.drop, spec.ground_z) == (BASE.drop, BASE.ground_z)  # the task's drop list and ground
    f = tmp_path / "m.yaml"
    f.write_text("groups:\n  a: '@attr:target_link'\n  b: [x, 'y*']\ndrop: []\nground_z: 0\n")
    spec = load_groups_file(f, BASE)
    assert spec.patterns == (("@attr:target_link",), ("x", "y*")) and spec.drop == () and spec.ground_z == 0
    for items, needle in [([], "no groups"), (["cube"], "is not NAME=PATTERN"), (["a=x", "a=y"], "given twice"),
                          (["a="], "empty pattern"), (["a=@robots"], "@robot and @attr:NAME"),
                          (["a=@attr:"], "@robot and @attr:NAME"), (["padding=x"], "reserved")]:
        with pytest.raises(UserError, match=needle):
            parse_group_args(items, BASE)
    for text, needle in [("groups: [a, b]\n", "must map"), ("cube: x\n", "expected a mapping"),
                         ("groups: {a: x}\ncolour: red\n", "unknown key"), ("groups: {a: 3}\n", "a string"),
                         ("groups: {a: x}\nground_z: low\n", "must be a number"), ("groups: {}\n", "no groups"),
                         ("groups: {a: x}\nenv: PushCube-v1\n", "not PickCube-v1")]:
        f.write_text(text)
        with pytest.raises(UserError, match=needle):
            load_groups_file(f, BASE, "PickCube-v1")


def test_a_conversion_with_user_groups_masks_what_they_name(cube_robot, pick_dataset):
    from bagbc.data.dataset import Dataset

    user, default = Dataset(cube_robot), Dataset(pick_dataset)
    m = user.manifest
    assert m["group_names"] == ["cube", "robot"] and m["group_spec"]["patterns"] == [["cube"], ["@robot"]]
    assert m["group_spec"]["drop"] == ["ground", "table-workspace"]  # the task's, kept
    assert m["group_source"].startswith("--groups-file") and m["group_matches"]["masks"][0] == {"actor": ["cube"],
                                                                                                 "link": []}
    assert m["group_matches"]["background"]["actor"] == ["goal_site"]
    # the built-in masks are cube, goal (goal_site: hidden from the cameras, so never a point), robot
    # and the camera mount PickCube lacks: the same points, masked cube 0, robot 1, background 2
    n = user.num_frames
    mine, theirs = user.read(np.arange(n)), default.read(np.arange(n))
    assert not (theirs["group"] == 1).any()
    np.testing.assert_array_equal(mine["xyz"], theirs["xyz"])
    remap = np.array([0, 255, 1, 2] + [255] * 252, dtype=np.uint8)
    np.testing.assert_array_equal(mine["group"], remap[theirs["group"]])
    assert (mine["group"] == 0).sum(1).min() > 0  # the cube is in every frame


def test_inspect_shows_each_groups_patterns_and_matches(cube_robot):
    r = run_cli("inspect", str(cube_robot), "--png", str(cube_robot.parent / "f.png"))
    assert r.returncode == 0, r.stderr
    assert "1 actor (cube)" in r.stdout and "15 links (panda_hand, " in r.stdout and "--groups-file" in r.stdout
    r = run_cli("inspect", "--env", "PickCube-v1", "--groups", "goal=goal_site", "arm=panda_link*")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert any(l.split()[:2] == ["goal", "goal_site"] and "1 actor (goal_site)" in l for l in lines), r.stdout
    assert any(l.split()[0] == "arm" and "9 links" in l for l in lines), r.stdout
    assert any(l.split()[0] == "background" and "cube" in l and "panda_hand" in l for l in lines), r.stdout


def test_bad_groups_give_one_line(pick_raw, tmp_path):
    out = tmp_path / "ds"
    r = run_cli("convert", str(pick_raw), "--out", str(out), "--groups", "cube=cube", "handle=link_*handle*")
    _assert_clean_failure(r, out, "group 'handle' (link_*handle*) is empty in PickCube-v1's scene: it matches nothing")
    r = run_cli("convert", str(pick_raw), "--out", str(out), "--groups", "target=@attr:target_link")
    _assert_clean_failure(r, out, "the env has no attribute 'target_link'")
    (tmp_path / "m.yaml").write_text("groups:\n  cube: [cube\n")
    r = run_cli("convert", str(pick_raw), "--out", str(out), "--groups-file", str(tmp_path / "m.yaml"))
    _assert_clean_failure(r, out, "not valid YAML at line 3")


def test_a_model_trained_on_user_groups_is_evaluated_with_them(cube_robot, tmp_path):
    from bagbc.policy import Policy

    run = tmp_path / "run"
    r = run_cli("train", "--data", str(cube_robot), "--out", str(run), "--preset", "cpu-small", "--batch-size", "8",
                "--steps", "2", "--log-every", "2", "--checkpoint-every", "2", *TINY_MODEL)
    assert r.returncode == 0, r.stderr
    policy = Policy.load(run, device="cpu")
    spec = json.loads((cube_robot / "manifest.json").read_text())["group_spec"]
    assert policy.env_spec().group_spec == spec
    env = policy.make_env()
    try:
        obs, _ = env.reset(seed=1000)
        policy.reset(obs, 1000)
        group = policy.observe(obs)["group"].numpy()
        assert set(np.unique(group)) <= {0, 1, 2, 255} and (group == 0).any() and (group == 1).any()
    finally:
        env.close()
    r = run_cli("eval", str(run), "--episodes", "1", "--max-steps", "2")
    assert r.returncode == 0, r.stderr
