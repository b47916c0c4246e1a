"""Starting or joining Ray, with clear errors."""

from __future__ import annotations

import os

from bagbc.errors import UserError


def ray_init(address: str):
    try:
        import ray
    except ImportError:
        raise UserError("Ray is not installed: pip install 'bagbc[ray]'") from None
    if ray.is_initialized():
        return ray
    kw = dict(include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    try:
        if address in ("", "local"):
            ray.init(num_cpus=os.cpu_count(), **kw)
        else:
            ray.init(address=address, **kw)
    except (ConnectionError, ValueError, RuntimeError) as e:
        raise UserError(f"cannot start or reach Ray at '{address}': {e}") from None
    return ray


def worker_resources(ray, workers: int) -> dict:
    """One GPU per worker where the cluster has GPUs, else an equal share of the CPUs."""
    res = ray.cluster_resources()
    gpus = int(res.get("GPU", 0))
    cpus = max(1, int(res.get("CPU", 1)))
    if gpus:
        return {"num_gpus": 1, "num_cpus": 1}
    return {"num_cpus": max(1, cpus // max(1, workers))}


def default_workers(ray, members: int) -> int:
    res = ray.cluster_resources()
    return max(1, min(members, int(res.get("GPU", 0)) or int(res.get("CPU", 1))))


def wait_all(ray, refs: list, on_result=None, on_poll=None, failure: str = "a Ray task failed", hint: str = "") -> None:
    """Wait for every task of ``refs``; ``on_result(value)`` as each finishes, ``on_poll(running)`` every
    2 s. A task that failed beyond its retries is a UserError: ``failure: Error: first line`` + ``hint``."""
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, timeout=2.0)
        for ref in done:
            try:
                value = ray.get(ref)
            except Exception as e:
                raise UserError(f"{failure}: {type(e).__name__}: {str(e).splitlines()[0]}{hint}") from None
            if on_result is not None:
                on_result(value)
        if on_poll is not None:
            on_poll(len(pending))
