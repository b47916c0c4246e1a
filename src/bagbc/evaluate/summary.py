"""An evaluation's summary: per split, object and round, every interval through bagbc.stats; and
its table in the terminal."""

from __future__ import annotations

import numpy as np

from bagbc.stats import binomial_se, object_mean, wilson_interval


def summarize(episodes: list[dict]) -> dict:
    """Per split, per object and per seed round; mean ± std over rounds, binomial s.e. and a
    Wilson 95% interval over all episodes."""
    def agg(eps):
        k = int(sum(bool(e["success_once"]) for e in eps))
        return {
            "episodes": len(eps),
            "successes": k,
            "success_se": binomial_se(k, len(eps)),
            "success_ci95": list(wilson_interval(k, len(eps))),
            "success_once": float(np.mean([e["success_once"] for e in eps])) if eps else float("nan"),
            "success_at_end": float(np.mean([e["success_at_end"] for e in eps])) if eps else float("nan"),
            "return": float(np.mean([e["return"] for e in eps])) if eps else float("nan"),
            "length": float(np.mean([e["length"] for e in eps])) if eps else float("nan"),
            "disagreement": float(np.mean([e["disagreement"] for e in eps])) if eps else float("nan"),
        }

    from bagbc.evaluate.warning import failure_warning

    out: dict = {"splits": {}}
    for split in sorted({e["split"] for e in episodes}):
        eps = [e for e in episodes if e["split"] == split]
        rounds = sorted({e["round"] for e in eps})
        per_round = [agg([e for e in eps if e["round"] == r])["success_once"] for r in rounds]
        objects = {o: agg([e for e in eps if e["object"] == o]) for o in sorted({e["object"] for e in eps})}
        by_object = object_mean([[bool(e["success_once"]) for e in eps]], [e["object"] for e in eps])
        out["splits"][split] = {
            **agg(eps),
            "success_by_round": per_round,
            "success_mean": float(np.mean(per_round)),
            "success_std": float(np.std(per_round)),
            "objects": objects,
            # the object is the unit of generalisation: each object weighs the same
            "success_object_mean": by_object.value,
            "success_object_ci95": [by_object.low, by_object.high],
            "warning": failure_warning(eps),
        }
    # disagreement as a warning: the members' spread (per episode: max, mean) vs failure, as AUROCs
    out["warning"] = failure_warning(episodes)
    if any(e.get("dropout_spread") for e in episodes):  # the learner's own uncertainty, as a baseline
        out["warning_dropout"] = failure_warning(episodes, key="dropout_spread")
    s = out["splits"]
    if "train" in s and "test" in s:  # the challenge's score: training and unseen objects alike
        out["challenge_score"] = (s["train"]["success_mean"] + s["test"]["success_mean"]) / 2
    return out


def print_table(summary: dict, title: str, members: int = 1) -> None:
    from rich.table import Table

    from bagbc.progress import console

    t = Table(title=title)
    for col in ("split", "object", "episodes", "success (once) ± s.e. [95% CI]", "success (end)", "return", "length", "disagreement"):
        t.add_column(col, justify="right" if col not in ("split", "object") else "left")
    for split, s in summary["splits"].items():
        for obj, o in s["objects"].items():
            t.add_row(split, obj, str(o["episodes"]), f"{o['success_once']:.2f} ± {o['success_se']:.2f}",
                      f"{o['success_at_end']:.2f}",
                      f"{o['return']:.1f}", f"{o['length']:.0f}", f"{o['disagreement']:.3f}")
        lo, hi = s["success_ci95"]
        t.add_row(f"[bold]{split}", "[bold]all", str(s["episodes"]),
                  f"[bold]{s['success_once']:.2f} ± {s['success_se']:.2f} [{lo:.2f}, {hi:.2f}]",
                  f"{s['success_at_end']:.2f}", f"{s['return']:.1f}", f"{s['length']:.0f}", f"{s['disagreement']:.3f}")
        if "success_object_mean" in s and len(s["objects"]) > 1:
            olo, ohi = s["success_object_ci95"]
            t.add_row(f"[bold]{split}", f"[bold]mean of {len(s['objects'])} objects", str(s["episodes"]),
                      f"[bold]{s['success_object_mean']:.2f} [{olo:.2f}, {ohi:.2f}]", "", "", "", "")
    console.print(t)
    from bagbc.evaluate.warning import warning_line

    if members > 1:
        console.print(warning_line(summary.get("warning")))
    if summary.get("warning_dropout"):
        console.print(warning_line(summary["warning_dropout"]).replace("disagreement", "dropout spread", 1))
    if "challenge_score" in summary:
        console.print(f"challenge score (mean of train and test success): {summary['challenge_score']:.3f}")
    console.print("s.e.: binomial standard error over all episodes; CI: Wilson 95% interval; mean of objects: "
                  "each object weighted equally, 95% bootstrap interval over objects (bagbc.stats)")
