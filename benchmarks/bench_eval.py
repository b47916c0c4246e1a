"""Evaluation: env steps/s with 1, 2 and 4 parallel envs, single learner vs 20-member ensemble,
and the env's own point-cloud steps/s against ManiSkill3's default set-up.

Also ``Policy.act`` latency for one raw observation (``python benchmarks/bench_eval.py policy_latency`` runs it alone)
and ``bagbc eval``'s steps/s before and after it moved onto the Policy object
(``python benchmarks/bench_eval.py policy_path``). A cabinet env's reset with the start-up objects
frozen out of garbage collection or not (``reset``). A drawer evaluation by the code before the
speed work and by this code (``cabinet_eval``). Where an evaluation step's time goes, part by part
(``step_profile``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path


from common import BEFORE_SPEED, OUT, SRC, bagbc_at, best_mean_seconds, report, source_at

ENV = "PushCube-v1"


def _raw_env_steps(env, n=60) -> float:
    env.reset(seed=0)
    a = env.action_space.sample() * 0
    env.step(a)
    t0 = time.perf_counter()
    for _ in range(n):
        env.step(a)
    return n / (time.perf_counter() - t0)


def policy_latency(points: int = 512, repeats: int = 30) -> None:
    """``Policy.act`` on one raw PushCube observation (observation -> frame -> ensemble mean), the
    small preset, 1 and 3 members; the best of 3 means over ``repeats`` calls. Measured on the 2-core
CPU box while another job loaded it (load ~5): 59 ms (1 member) and 57 ms (3 members; the members
are stacked, one forward), of which observation -> frame 11-16 ms."""
    import torch

    from bagbc.model import Ensemble, preset
    from bagbc.policy import Policy
    from bagbc.tasks import get_task

    dev = "cuda" if torch.cuda.is_available() else "cpu"
    meta = {"tasks": [ENV], "control_mode": "pd_ee_delta_pos", "env_kwargs": {}, "demo_length": {},
            "obs": {"points": points, "per_group": 50, "masked_total": None, "camera": None, "render": "fast",
                    "decimate_keep": 0.1, "state_keys": None},
            "group_spec": get_task(ENV).groups.to_dict(),
            "state_layout": [["agent/qpos", 9], ["agent/qvel", 9], ["extra/tcp_pose", 7]]}
    for members in (1, 3):
        model = Ensemble(preset("small", state_dim=25, action_dim=4, num_groups=3, members=members)).to(dev)
        policy = Policy(model, meta, device=dev)
        env = policy.make_env(max_steps=50)
        obs, _ = env.reset(seed=0)
        policy.reset(obs, seed=0)

        act = best_mean_seconds(lambda: policy.act(obs), repeats)
        observe = best_mean_seconds(lambda: policy.observe(obs), repeats)
        env.close()
        report(f"policy_act_latency small members={members} points={points} device={dev}", act_ms=1e3 * act,
               observe_ms=1e3 * observe, model_ms=1e3 * (act - observe))


#: The last commit whose ``bagbc eval`` did not go through :class:`bagbc.policy.Policy` (the parent
#: of the commit that moved it there).
BEFORE_POLICY = "4133a64^"


def policy_path(episodes: int = 6, max_steps: int = 60, rounds: int = 2) -> None:
    """``bagbc eval`` env steps/s of the code before the Policy object (``BEFORE_POLICY``, taken
    from this repository's history with ``git archive``) and of this code, on the same model and
    episode seeds, interleaved ``rounds`` times, best of each. The model is made by the old code
    (collect 4 PushCube demonstrations, convert, 20 training steps), which both codes load."""
    work = OUT / "policy-path"
    work.mkdir(parents=True, exist_ok=True)
    old = source_at(BEFORE_POLICY, "policy_path")
    if old is None:
        return

    demos, data, run = work / "demos", work / "data", work / "run"
    if not (run / "model").exists():
        bagbc_at(old, "collect", "--env", ENV, "--episodes", "4", "--out", str(demos))
        bagbc_at(old, "convert", str(demos / f"{ENV}.h5"), "--out", str(data), "--control-mode", "pd_ee_delta_pos",
              "--obs.points", "512", "--overwrite")
        bagbc_at(old, "train", "--data", str(data), "--preset", "cpu-small", "--steps", "20", "--out", str(run),
              "--overwrite")
    best = {"before": 0.0, "after": 0.0}
    for r in range(rounds):
        for name, src in (("before", old), ("after", SRC)):
            out = work / f"eval-{name}"
            bagbc_at(src, "eval", str(run), "--episodes", str(episodes), "--max-steps", str(max_steps), "--out", str(out),
                  "--overwrite")
            best[name] = max(best[name], json.loads((out / "results.json").read_text())["timing"]["steps_per_s"])
    report(f"eval_steps before_vs_after_policy episodes={episodes} max_steps={max_steps}",
           before_steps_per_s=best["before"], after_steps_per_s=best["after"], ratio=best["after"] / best["before"])


CABINET_MODEL = Path(__file__).resolve().parent.parent / "results" / "cabinets" / "runs" / "drawer" / "single-s0" / "model"


def cabinet_eval(episodes: int = 6, rounds: int = 2) -> None:
    """``bagbc eval`` env steps/s on balanced validation drawers, one shipped drawer policy (lit
    data): the code at ``BEFORE_SPEED`` in one env; this code in one env on the same lit
    observation (the code's own gain: the success counts must be equal); and this code as a study
    evaluates now, the same model relabelled unlit in two envs (the whole gain; the observation
    changed, so its successes are not compared). Interleaved ``rounds`` times, best of each."""
    if not CABINET_MODEL.exists():
        print(f"cabinet_eval: skipped (no {CABINET_MODEL})")
        return
    old = source_at(BEFORE_SPEED, "cabinet_eval")
    if old is None:
        return
    new = SRC
    work = OUT / "cabinet-eval"
    lit = _model_copy(CABINET_MODEL, work / "lit" / "model")
    unlit = _model_copy(CABINET_MODEL, work / "unlit" / "model", "unlit")
    arms = {"before": (old, lit, 1), "after_same_obs": (new, lit, 1), "after_as_studies": (new, unlit, 2)}
    best = {k: 0.0 for k in arms}
    success = {}
    for _ in range(rounds):
        for name, (src, model, n_envs) in arms.items():
            out = work / f"eval-{name}"
            bagbc_at(src, "eval", str(model), "--split", "val", "--balanced", "--episodes", str(episodes),
                     "--num-envs", str(n_envs), "--out", str(out), "--overwrite")
            res = json.loads((out / "results.json").read_text())
            best[name] = max(best[name], res["timing"]["steps_per_s"])
            success[name] = [bool(e["success_once"]) for e in res["episodes"]]
    report(f"eval_steps BagbcOpenDrawer-v1 val balanced episodes={episodes}", before_steps_per_s=best["before"],
           after_same_obs_steps_per_s=best["after_same_obs"], after_as_studies_steps_per_s=best["after_as_studies"],
           code_ratio=best["after_same_obs"] / best["before"], whole_ratio=best["after_as_studies"] / best["before"],
           same_successes=success["before"] == success["after_same_obs"])


def env_restart(rounds: int = 3) -> None:
    """Making an observed env after the previous one was closed and collected (every evaluation,
    conversion and test does it): with bagbc's held render system (bagbc.envs.make) vs released, so
    that SAPIEN starts its renderer again. Mean seconds to make and reset, the first env aside."""
    import gc

    import bagbc.envs.make as make
    from bagbc.sim.observe import ObsConfig
    from bagbc.envs.scene import make_observed_env

    times = {}
    for name, release in (("held", False), ("released", True)):
        got = []
        for i in range(rounds + 1):
            t0 = time.perf_counter()
            env, observer = make_observed_env(ENV, ObsConfig(points=512), None, control_mode="pd_ee_delta_pos")
            env.reset(seed=0)
            if i:
                got.append(time.perf_counter() - t0)
            env.close()
            del env, observer
            if release:
                make._LIVE_RENDER_SYSTEM = None
            gc.collect()
        times[name] = sum(got) / len(got)
    report(f"env_restart {ENV} pointcloud rounds={rounds}", held_s=times["held"], released_s=times["released"],
           ratio=times["released"] / times["held"])


def reset(cabinets: int = 12) -> None:
    """A drawer env's reset (a new cabinet every episode: ManiSkill3 rebuilds the scene and runs a
    full garbage collection) with a 20-member model in memory, as in an evaluation: the objects
    alive at start-up walked by every collection (unfrozen) vs moved to the permanent generation,
    as bagbc.envs.make does (frozen). Mean seconds a reset, interleaved rounds."""
    import gc

    from bagbc.envs.cabinets import TRAIN_IDS
    from bagbc.envs.make import make_env
    from bagbc.model import Ensemble, preset

    model = Ensemble(preset("small", state_dim=25, action_dim=8, num_groups=3, members=20))  # held, as in an eval
    env = make_env("BagbcOpenDrawer-v1", obs_mode="none")
    u = env.unwrapped
    got = {"unfrozen": [], "frozen": []}
    ids = list(TRAIN_IDS[:cabinets])
    for r in range(2):
        for name in ("unfrozen", "frozen"):
            gc.unfreeze() if name == "unfrozen" else gc.freeze()
            t0 = time.perf_counter()
            for cid in ids:
                u.object_ids = (cid,)
                env.reset(seed=cid)
            got[name].append((time.perf_counter() - t0) / len(ids))
    env.close()
    del model
    unfrozen, frozen = min(got["unfrozen"]), min(got["frozen"])
    report(f"reset BagbcOpenDrawer-v1 cabinets={cabinets}", unfrozen_s=unfrozen, frozen_s=frozen,
           ratio=unfrozen / frozen)


def _shading_child(env_id: str, shading: str, steps: int = 300) -> None:
    """One fresh process (SAPIEN's shaders not yet compiled): start-up and env steps/s of an
    observed cabinet env with ``shading``; prints one JSON line (the last frame's points too)."""
    os.environ["BAGBC_PROGRESS"] = "0"
    t0 = time.perf_counter()
    import numpy as np
    import torch

    from bagbc.envs.scene import make_observed_env
    from bagbc.sim.observe import ObsConfig
    from bagbc.tasks import get_task

    t_import = time.perf_counter()
    env, observer = make_observed_env(env_id, ObsConfig(points=512, frame="centred", shading=shading),
                                      get_task(env_id).groups, control_mode="pd_ee_delta_pose",
                                      env_kwargs={"split": "val"})
    obs, _ = env.reset(seed=0)
    observer.reset(obs)
    frame = observer.process(obs, torch.Generator().manual_seed(0))
    t_first = time.perf_counter()
    a = env.action_space.sample() * 0
    t1 = time.perf_counter()
    for _ in range(steps):
        obs, *_ = env.step(a)
        frame = observer.process(obs, torch.Generator().manual_seed(0))
    dt = time.perf_counter() - t1
    raw = obs["pointcloud"]
    print("RESULT " + json.dumps({
        "import_s": t_import - t0, "first_frame_s": t_first - t_import, "start_s": t_first - t0, "steps_per_s": steps / dt,
        "xyzw": np.asarray(raw["xyzw"][0]).tolist(), "seg": np.asarray(raw["segmentation"][0, :, 0]).tolist(),
        "group": np.asarray(frame["group"]).reshape(-1).tolist()}), flush=True)


def shading(envs=("BagbcOpenDrawer-v1", "BagbcOpenDoor-v1")) -> None:
    """Lit (ManiSkill3's default camera shader) vs unlit (SAPIEN's one-pass shader) on the cabinet
    tasks, each in a fresh process: seconds from the imports to the first observed frame (the
    shaders' compilation included), env steps/s with the point clouds made (zero actions, 300
    steps), and how far the unlit points lie from the lit ones after the same steps (masks equal).
    Two rounds, interleaved; the best of each (machine noise only ever adds time)."""
    import numpy as np

    for env_id in envs:
        got = {}
        for _ in range(2):
            for shade in ("lit", "unlit"):
                out = subprocess.run([sys.executable, __file__, "_shading_child", env_id, shade], capture_output=True,
                                     text=True, check=True).stdout
                new = json.loads(next(l for l in out.splitlines() if l.startswith("RESULT "))[7:])
                old = got.get(shade)
                if old is not None:
                    for k in ("import_s", "first_frame_s", "start_s"):
                        new[k] = min(new[k], old[k])
                    new["steps_per_s"] = max(new["steps_per_s"], old["steps_per_s"])
                got[shade] = new
        lit, unlit = (np.asarray(got[k]["xyzw"]) for k in ("lit", "unlit"))
        seen = lit[:, 3] > 0
        near = seen & (np.linalg.norm(lit[:, :3] - lit[seen, :3].mean(0), axis=1) < 3.0)
        dist_mm = 1e3 * np.linalg.norm(lit[near, :3] - unlit[near, :3], axis=1)
        report(f"shading {env_id} lit_vs_unlit",
               first_frame_lit_s=got["lit"]["first_frame_s"], first_frame_unlit_s=got["unlit"]["first_frame_s"],
               imports_to_first_frame_lit_s=got["lit"]["start_s"], imports_to_first_frame_unlit_s=got["unlit"]["start_s"],
               steps_lit_per_s=got["lit"]["steps_per_s"], steps_unlit_per_s=got["unlit"]["steps_per_s"],
               ratio=got["unlit"]["steps_per_s"] / got["lit"]["steps_per_s"],
               masks_equal=got["lit"]["seg"] == got["unlit"]["seg"], groups_equal=got["lit"]["group"] == got["unlit"]["group"],
               points_max_mm=float(dist_mm.max()), points_mean_mm=float(dist_mm.mean()))


def _model_copy(model: Path, folder: Path, shading: str | None = None) -> Path:
    """A copy of a shipped model, relabelled to ``shading`` ("unlit": the cameras studies evaluate
    with now; a model without the field reads as lit, which the old code knows too)."""
    import shutil

    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(model, folder)
    if shading is not None:
        meta = json.loads((folder / "model.json").read_text())
        meta["obs"]["shading"] = shading
        (folder / "model.json").write_text(json.dumps(meta))
    return folder


def step_profile(episodes: int = 2, max_steps: int | None = None) -> None:
    """Where an evaluation step's time goes, for one shipped drawer and one door policy, single and
    3-member, acting through ``Policy`` as ``bagbc eval`` does (one env, validation cabinets,
    unlit cameras as studies evaluate): per step, physics (``scene.step``), rendering (scene
    update, camera capture, the wait for the pictures and reading them back; ``render_submit``:
    the update and capture alone), ManiSkill3's point-cloud assembly,
    the env's other work (controller, evaluation, reward, state), bagbc's observation
    (masks, quotas, downsampling), the policy's forward, and the loop's own Python. Resets apart.
    ``max_steps``: an episode's limit (default: the policy's own, as ``bagbc eval``)."""
    import mani_skill.envs.sapien_env as sapien_env
    import torch

    from bagbc.policy import Policy

    root = Path(__file__).resolve().parent.parent / "results" / "cabinets" / "runs"
    parts = ["physics", "render", "to_pointcloud", "env_other", "observe", "forward", "loop"]
    for task, env_id in (("drawer", "BagbcOpenDrawer-v1"), ("door", "BagbcOpenDoor-v1")):
        for learner in ("single", "ensemble3"):
            model = root / task / f"{learner}-s0" / "model"
            if not model.exists():
                print(f"step_profile: skipped (no {model})")
                return
            policy = Policy.load(_model_copy(model, OUT / "step-profile" / f"{task}-{learner}" / "model", "unlit"), device="cpu")
            env = policy.make_env(split="val", max_steps=max_steps)
            base = env.unwrapped
            acc = {k: 0.0 for k in ["step", "act", "update", "capture", *parts]}

            def timed(obj, name, key):
                f = getattr(obj, name)

                def wrapped(*a, **k):
                    t0 = time.perf_counter()
                    try:
                        return f(*a, **k)
                    finally:
                        acc[key] += time.perf_counter() - t0
                setattr(obj, name, wrapped)
                return f

            scene_cls = type(base.scene)  # a cabinet's reset builds a new scene: its class is timed
            originals = {name: (name in vars(scene_cls), timed(scene_cls, name, key))
                         for name, key in (("step", "physics"), ("update_render", "update"))}
            timed(base, "capture_sensor_data", "capture")
            timed(base, "_get_obs_sensor_data", "render")
            timed(policy, "observe", "observe")
            timed(policy, "act_frames", "forward")
            to_pc = sapien_env.sensor_data_to_pointcloud

            def pointcloud(*a, **k):
                t0 = time.perf_counter()
                try:
                    return to_pc(*a, **k)
                finally:
                    acc["to_pointcloud"] += time.perf_counter() - t0
            steps, resets, loop_s = 0, 0.0, 0.0
            sapien_env.sensor_data_to_pointcloud = pointcloud
            try:
                for ep in range(episodes):
                    before = dict(acc)  # a reset's own physics and rendering are not a step's
                    t0 = time.perf_counter()
                    obs, _ = env.reset(seed=2000 + ep)
                    policy.reset(obs, seed=2000 + ep)
                    resets += time.perf_counter() - t0
                    if ep == 0:
                        with torch.inference_mode():
                            policy.act(obs)  # the first forward's one-off allocations are not a step's
                    acc.update(before)
                    t_loop = time.perf_counter()
                    with torch.inference_mode():
                        done = False
                        while not done:
                            t0 = time.perf_counter()
                            action = policy.act(obs)
                            acc["act"] += time.perf_counter() - t0
                            t0 = time.perf_counter()
                            obs, _, term, trunc, _ = env.step(action)
                            acc["step"] += time.perf_counter() - t0
                            steps += 1
                            done = bool((term | trunc).any())
                    loop_s += time.perf_counter() - t_loop
            finally:
                sapien_env.sensor_data_to_pointcloud = to_pc
                for name, (own, f) in originals.items():
                    setattr(scene_cls, name, f) if own else delattr(scene_cls, name)
                env.close()
            acc["env_other"] = acc["step"] - acc["physics"] - acc["render"] - acc["to_pointcloud"]
            acc["loop"] = loop_s - acc["step"] - acc["act"]
            ms = {f"{k}_ms": 1e3 * acc[k] / steps for k in parts}
            report(f"step_profile {env_id} {learner} val episodes={episodes} steps={steps}", **ms,
                   render_submit_ms=1e3 * (acc["update"] + acc["capture"]) / steps, step_ms=1e3 * loop_s / steps,
                   reset_s=resets / episodes,
                   render_share=acc["render"] / loop_s)


def main() -> None:
    os.environ["BAGBC_PROGRESS"] = "0"
    import gymnasium as gym

    from bagbc.evaluate.envs import EnvSpec
    from bagbc.evaluate.rollout import run_episodes
    from bagbc.model import Ensemble, preset
    from bagbc.policy import Policy
    from bagbc.tasks import get_task
    from bagbc.sim.observe import ObsConfig
    from bagbc.sim.quiet import quiet_maniskill
    from bagbc.envs.scene import make_observed_env

    quiet_maniskill()
    # -- the env alone: ManiSkill3's default point-cloud set-up vs bagbc's -----------------------
    default = gym.make(ENV, obs_mode="pointcloud", control_mode="pd_ee_delta_pos", sim_backend="cpu")
    ms = _raw_env_steps(default)
    default.close()
    env, observer = make_observed_env(ENV, ObsConfig(points=512), get_task(ENV).groups, control_mode="pd_ee_delta_pos")
    ours = _raw_env_steps(env)
    obs, _ = env.reset(seed=0)
    observer.reset(obs)
    t0 = time.perf_counter()
    for _ in range(60):
        obs, *_ = env.step(env.action_space.sample() * 0)
        observer.process(obs)
    ours_processed = 60 / (time.perf_counter() - t0)
    env.close()
    report(f"env_steps {ENV} pointcloud", maniskill_default_per_s=ms, bagbc_per_s=ours,
           bagbc_with_downsampling_per_s=ours_processed, ratio=ours / ms)

    # -- full evaluation rollouts -----------------------------------------------------------------
    meta_obs = {"points": 512, "per_group": 50, "masked_total": None, "camera": None, "render": "fast",
                "decimate_keep": 0.1, "state_keys": None}
    spec = EnvSpec(env_id=ENV, control_mode="pd_ee_delta_pos", obs=meta_obs, group_spec=get_task(ENV).groups.to_dict(),
                   max_steps=40, env_kwargs={})
    layout = [["agent/qpos", 9], ["agent/qvel", 9], ["extra/tcp_pose", 7]]
    meta = {"state_layout": layout, "tasks": [ENV], "control_mode": "pd_ee_delta_pos"}
    single = Ensemble(preset("small", state_dim=25, action_dim=4, num_groups=3)).eval()
    ens = Ensemble(preset("small", state_dim=25, action_dim=4, num_groups=3, members=20, feature_diversity=True)).eval()
    seeds = list(range(10_000, 10_000 + 6))
    for n_envs in (1, 2, 4):
        _, t = run_episodes(Policy(single, meta), spec, seeds, num_envs=n_envs)
        report(f"eval_steps single envs={n_envs}", steps_per_s=t["steps_per_s"],
               policy_ms_per_step=1e3 * t["policy_seconds"] / t["env_steps"] * n_envs)
    best = {"single": 0.0, "ensemble20": 0.0}
    for _ in range(2):  # interleaved, best of two: machine noise hits both alike
        for name, m in (("single", single), ("ensemble20", ens)):
            _, t = run_episodes(Policy(m, meta), spec, seeds, num_envs=1)
            best[name] = max(best[name], t["steps_per_s"])
    report("eval_steps ensemble20_vs_single envs=1", single_steps_per_s=best["single"],
           ensemble20_steps_per_s=best["ensemble20"], ratio=best["ensemble20"] / best["single"])
    policy_latency()
    policy_path()
    env_restart()
    reset()
    cabinet_eval()
    shading()
    step_profile()


if __name__ == "__main__":
    from common import bench_args

    if len(sys.argv) == 4 and sys.argv[1] == "_shading_child":  # one of shading()'s fresh processes
        _shading_child(sys.argv[2], sys.argv[3])
        sys.exit(0)
    part = bench_args(__doc__, ["policy_latency", "policy_path", "env_restart", "reset", "cabinet_eval", "shading",
                                "step_profile"]).part
    if part == "shading":
        shading()
    elif part == "policy_latency":
        os.environ["BAGBC_PROGRESS"] = "0"
        policy_latency()
    elif part == "policy_path":
        policy_path()
    elif part == "env_restart":
        env_restart()
    elif part == "reset":
        reset()
    elif part == "cabinet_eval":
        cabinet_eval()
    elif part == "step_profile":
        os.environ["BAGBC_PROGRESS"] = "0"
        step_profile()
    else:
        main()
