"""The model: train-step speed of the efficient vs masked form, stacked ensemble vs a loop of
members, and inference latency for one observation."""

from __future__ import annotations

import time

import torch

from common import report


def _data(M, B, P, S=38, A=13, C=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(M, B, P, 3, generator=g), torch.randint(0, 256, (M, B, P, 3), dtype=torch.uint8, generator=g),
            torch.randint(0, C + 1, (M, B, P), dtype=torch.uint8, generator=g), torch.randn(M, B, S, generator=g),
            torch.randn(M, B, A, generator=g))


def _step(model, data, form="efficient"):
    opt = torch.optim.Adam(model.parameters(), 3e-4, fused=True)

    def f():
        loss = ((model(*data[:4], form=form) - data[4]) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return f


def _time(f, repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        f()
    t0 = time.perf_counter()
    for _ in range(repeats):
        f()
    return (time.perf_counter() - t0) / repeats


def main() -> None:
    from bagbc.model import Ensemble, preset

    dev = "cuda" if torch.cuda.is_available() else "cpu"
    B, P = (16, 1200) if dev == "cpu" else (128, 1200)
    torch.manual_seed(0)
    model = Ensemble(preset("baseline")).to(dev)
    data = [t.to(dev) for t in _data(1, B, P)]
    # interleave the two forms so that machine noise hits both alike
    t = {"efficient": [], "masked": []}
    for _ in range(3):
        for form in t:
            t[form].append(_time(_step(model, data, form), repeats=3))
    eff, masked = min(t["efficient"]), min(t["masked"])
    print(f"train_step baseline samples_per_s={B / eff:.1f}", flush=True)
    report(f"train_step masked_form device={dev} batch={B} points={P}", samples_per_s=B / masked)
    report("train_step ratio efficient_vs_masked", speedup=masked / eff)

    # stacked M = 20 ensemble vs a Python loop over 20 separate members, same batch per member
    M = 20
    one_step = min(_time(_step(Ensemble(preset("baseline")).to(dev), data), repeats=3) for _ in range(2))
    ens = Ensemble(preset("baseline", members=M)).to(dev)
    stacked_data = [t.to(dev) for t in _data(M, B, P, seed=1)]
    stacked = min(_time(_step(ens, stacked_data), repeats=2) for _ in range(2))
    members = [Ensemble(preset("baseline", seed=j)).to(dev) for j in range(M)]
    steps = [_step(m, [t[j : j + 1] for t in stacked_data]) for j, m in enumerate(members)]
    loop = _time(lambda: [s() for s in steps], repeats=2)
    del members, steps
    report(f"ensemble_step M={M} device={dev} batch_per_member={B}", stacked_s=stacked, loop_s=loop,
           one_member_s=one_step, stacked_vs_20x_one=stacked / (M * one_step), loop_vs_stacked=loop / stacked)

    # inference latency for one observation: single learner vs 20-member ensemble
    obs = [t[:, :1] for t in data[:4]]
    for m, name in ((Ensemble(preset("baseline")).to(dev).eval(), "single"), (ens.eval(), "ensemble20")):
        f = lambda: m.act(*[o[0] for o in obs])  # noqa: E731
        lat = min(_time(f, repeats=10, warmup=2) for _ in range(3))
        report(f"inference_latency {name} device={dev}", ms=lat * 1e3)


if __name__ == "__main__":
    from common import bench_args

    bench_args(__doc__)
    main()
