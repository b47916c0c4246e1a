"""Envs for evaluation, observed exactly as at conversion time (point clouds or ManiSkill3 states).

``LocalEnv``: one CPU simulator and the Policy's observation step (:class:`bagbc.policy.PolicyObserver`)
in this process. ``ProcessEnvs``: N of them, in
worker processes when N > 1 (each renders its own cameras); the policy runs once per step in the
main process on the batch of observations. Frames come back as dicts of numpy arrays.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
import numpy as np

from bagbc.policy import EnvSpec, open_env

__all__ = ["EnvSpec", "LocalEnv", "ProcessEnvs"]


def _info_value(info: dict, key: str) -> float:
    v = info.get(key)
    if v is None:
        return 0.0
    return float(v.float().mean()) if hasattr(v, "float") else float(np.mean(v))


def _frame_numpy(f: dict) -> dict:
    return {k: v.cpu().numpy() for k, v in f.items()}


class LocalEnv:
    """One CPU env with its observer, inside a worker (or the main process)."""

    def __init__(self, spec: EnvSpec, render: bool):
        from bagbc.tasks import get_task

        self.env, self.observer = open_env(spec, render=render)
        self.task = get_task(spec.env_id)
        self.render_on = render

    def reset(self, seed: int, object_index: int | None = None) -> dict:
        """A new episode from ``seed``; ``object_index`` names its object (balanced evaluation)."""
        from bagbc.envs.objects import OBJECT_OPTION

        options = None if object_index is None else {OBJECT_OPTION: int(object_index)}
        obs, _ = self.env.reset(seed=int(seed), options=options)
        self.observer.reset(obs, seed)
        frame = _frame_numpy(self.observer(obs))
        base = self.env.unwrapped
        return {"frame": frame, "object": self.task.episode_object(self.env), "layout": self.observer.layout,
                "action_dim": int(np.prod(base.single_action_space.shape)), "control_mode": base.control_mode}

    def step(self, action: np.ndarray) -> dict:
        obs, reward, terminated, truncated, info = self.env.step(action.reshape(1, -1))
        out = {
            "frame": _frame_numpy(self.observer(obs)),
            "reward": float(reward.float().mean()) if hasattr(reward, "float") else float(reward),
            "success": _info_value(info, "success") > 0.5,
        }
        if self.render_on:
            img = self.env.render()
            out["image"] = (img.cpu().numpy() if hasattr(img, "cpu") else np.asarray(img))[0]
        return out

    def close(self):
        self.env.close()


def _worker(spec: EnvSpec, render: bool, conn, threads: int) -> None:
    # N workers share the machine: each renders (lavapipe) and computes with its share of cores
    os.environ["LP_NUM_THREADS"] = str(threads)
    try:
        import torch

        torch.set_num_threads(threads)
        env = LocalEnv(spec, render)
        conn.send(("ready", None))
        while True:
            cmd, arg = conn.recv()
            if cmd == "reset":
                conn.send(("ok", env.reset(*arg)))
            elif cmd == "step":
                conn.send(("ok", env.step(arg)))
            elif cmd == "close":
                env.close()
                conn.send(("ok", None))
                return
    except BaseException as e:
        try:
            conn.send(("error", f"{type(e).__name__}: {e}\n{traceback.format_exc()}"))
        except Exception:
            pass


class ProcessEnvs:
    """N CPU envs; with N = 1 the env lives in this process (no start-up cost)."""

    def __init__(self, spec: EnvSpec, num_envs: int, render_first: int = 0):
        self.n = num_envs
        self.local = None
        if num_envs == 1:
            self.local = LocalEnv(spec, render=render_first > 0)
            return
        ctx = mp.get_context("spawn")
        self.conns, self.procs = [], []
        threads = max(1, (os.cpu_count() or 1) // num_envs)
        for i in range(num_envs):
            a, b = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(spec, i < render_first, b, threads), daemon=True)
            p.start()
            self.conns.append(a)
            self.procs.append(p)
        for c in self.conns:
            self._recv(c)

    @staticmethod
    def _recv(conn):
        kind, val = conn.recv()
        if kind == "error":
            raise RuntimeError(f"evaluation worker failed: {val}")
        return val

    def reset(self, i: int, seed: int, object_index: int | None = None) -> dict:
        if self.local is not None:
            return self.local.reset(seed, object_index)
        self.conns[i].send(("reset", (seed, object_index)))
        return self._recv(self.conns[i])

    def step(self, actions: dict[int, np.ndarray]) -> dict[int, dict]:
        if self.local is not None:
            return {i: self.local.step(a) for i, a in actions.items()}
        for i, a in actions.items():
            self.conns[i].send(("step", a))
        return {i: self._recv(self.conns[i]) for i in actions}

    def close(self) -> None:
        if self.local is not None:
            self.local.close()
            return
        for c, p in zip(self.conns, self.procs):
            try:
                c.send(("close", None))
                c.recv()
            except Exception:
                pass
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
