"""Training samples/s per member for M = 1, 5, 20 (cpu-small and baseline presets); on CUDA also the
ensemble paper's scale (its robust learner at 1200 points, M = 20, batch 1024): samples/s, GPU memory
and the hours its 150k-step schedule would take.

Also ``recipe``: ``bagbc train`` at the studies' recipe (cpu-small, 512 points, batch 128) by the code
before the speed work (``BEFORE_SPEED``) and by this code on the same drawer data, side by side, with
whether both logged the same losses."""

from __future__ import annotations

import json
import time

import torch

from common import BEFORE_SPEED, OUT, SRC, bagbc_at, report, source_at

DRAWER = "BagbcOpenDrawer-v1"


def main(part: str | None = None) -> None:
    if part in (None, "recipe"):
        recipe()
    if part == "recipe":
        return
    from bagbc.model import Ensemble, preset
    from bagbc.train.augment import AugmentConfig
    from bagbc.train.learner import batch_loss

    dev = "cuda" if torch.cuda.is_available() else "cpu"
    cases = [("small", 512, 64, 25, 4), ("baseline", 1200, 16, 38, 13)]
    aug = AugmentConfig(rgb_permute=True, color_jitter=0.025, xyz_jitter=0.001)
    if dev == "cuda":
        paper_scale(dev, aug)
    else:
        print("train paper-scale: skipped (no CUDA device; the ensemble paper's network at 1200 points, "
              "M = 20, batch 1024 is a GPU workload)", flush=True)
    for name, P, B, S, A in cases:
        for M in (1, 5, 20):
            model = Ensemble(preset(name, state_dim=S, action_dim=A, num_groups=3, members=M,
                                   feature_diversity=M > 1)).to(dev)
            opt = torch.optim.AdamW(model.parameters(), 1e-3, fused=True)
            g = torch.Generator().manual_seed(0)
            batch = {"xyz": torch.randn(M, B, P, 3, generator=g), "rgb": torch.randint(0, 256, (M, B, P, 3), dtype=torch.uint8, generator=g),
                     "group": torch.randint(0, 4, (M, B, P), dtype=torch.uint8, generator=g), "state": torch.randn(M, B, S, generator=g),
                     "action": torch.randn(M, B, A, generator=g), "task": torch.zeros(M, B, dtype=torch.long)}
            batch = {k: v.to(dev) for k, v in batch.items()}

            def step(k):
                loss = batch_loss(model, batch, aug, 0, k, dev == "cuda").sum()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()

            step(0)
            n = 3 if name == "baseline" and M == 20 else 6
            t0 = time.perf_counter()
            for k in range(n):
                step(k + 1)
            dt = (time.perf_counter() - t0) / n
            report(f"train preset={name} points={P} batch={B} members={M} device={dev}",
                   samples_per_s_per_member=B / dt, samples_per_s_total=M * B / dt)


def recipe(steps: int = 300, log_every: int = 50, rounds: int = 2) -> None:
    """Samples/s of one member trained by ``bagbc train`` at the studies' recipe on the same drawer
    data (4 demonstrations, collected and converted by the old code, which both codes read), by the
    code at ``BEFORE_SPEED`` and by this code, interleaved ``rounds`` times, best of each. The rate of
    a run is its logged rows' after the first (start-up and warm-up excluded); no validation frames
    (--val-fraction 0), so only training steps are timed. Same seed and data: the losses must agree."""
    old = source_at(BEFORE_SPEED, "recipe")
    if old is None:
        return
    new = SRC
    work = OUT / "train-recipe"
    demos, data = work / "demos", work / "data"
    if not (data / "manifest.json").exists():
        bagbc_at(old, "collect", "--env", DRAWER, "--episodes", "4", "--out", str(demos), "--overwrite")
        bagbc_at(old, "convert", str(demos / f"{DRAWER}.h5"), "--out", str(data), "--obs.points", "512",
                 "--obs.per-group", "50", "--obs.frame", "centred", "--overwrite")
    best, losses = {"before": 0.0, "after": 0.0}, {}
    for _ in range(rounds):
        for name, src in (("before", old), ("after", new)):
            run = work / f"run-{name}"
            bagbc_at(src, "train", "--data", str(data), "--preset", "cpu-small", "--steps", str(steps),
                     "--batch-size", "128", "--lr", "0.002", "--val-fraction", "0", "--log-every", str(log_every),
                     "--seed", "0", "--out", str(run), "--overwrite")
            rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
            rows = [r for r in rows if "samples_per_s" in r]
            best[name] = max(best[name], sum(r["samples_per_s"] for r in rows[1:]) / max(len(rows) - 1, 1))
            losses[name] = [r["loss"] for r in rows]
    report(f"train_recipe {DRAWER} preset=cpu-small points=512 batch=128 steps={steps}",
           before_samples_per_s=best["before"], after_samples_per_s=best["after"],
           ratio=best["after"] / best["before"], same_losses=losses["before"] == losses["after"])


def paper_scale(dev: str, aug, steps: int = 150_000) -> None:
    """The ensemble paper's run: 20 robust learners, batch 1024, 1200 points, 150k steps."""
    from bagbc.model import Ensemble, preset
    from bagbc.train.learner import batch_loss

    M, B, P, S, A = 20, 1024, 1200, 38, 13
    model = Ensemble(preset("robust", state_dim=S, action_dim=A, num_groups=3, members=M,
                            feature_diversity=True)).to(dev)
    opt = torch.optim.Adam(model.parameters(), 3e-4, fused=True)
    batch = {"xyz": torch.randn(M, B, P, 3, device=dev), "rgb": torch.randint(0, 256, (M, B, P, 3), dtype=torch.uint8, device=dev),
             "group": torch.randint(0, 4, (M, B, P), dtype=torch.uint8, device=dev), "state": torch.randn(M, B, S, device=dev),
             "action": torch.randn(M, B, A, device=dev), "task": torch.zeros(M, B, dtype=torch.long, device=dev)}
    torch.cuda.reset_peak_memory_stats()

    def step(k):
        loss = batch_loss(model, batch, aug, 0, k, True).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step(0)
    torch.cuda.synchronize()
    t0 = time.perf_counter()
    for k in range(3):
        step(k + 1)
    torch.cuda.synchronize()
    dt = (time.perf_counter() - t0) / 3
    report(f"train paper-scale preset=robust points={P} batch={B} members={M} device={torch.cuda.get_device_name(0)}",
           samples_per_s_total=M * B / dt, gpu_memory_gb=torch.cuda.max_memory_allocated() / 2**30,
           hours_for_150k_steps=steps * dt / 3600)


if __name__ == "__main__":
    from common import bench_args

    main(bench_args(__doc__, ["recipe"]).part)
