"""Training samples/s per member for M = 1, 5, 20 (cpu-small and baseline presets); on CUDA also the
ensemble paper's scale (its robust learner at 1200 points, M = 20, batch 1024): samples/s, GPU memory
and the hours its 150k-step schedule would take."""

from __future__ import annotations

import time

import torch

from common import report


def main() -> None:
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

    bench_args(__doc__)
    main()
