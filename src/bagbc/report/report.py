"""``bagbc report``: training curves, success per object (train vs unseen) and comparison tables.

Runs that differ in a few settings are laid out as the papers' ablation tables: one row per
setting, the varied knobs as columns (the ensemble paper Tables 2-3: batch B, dropout D, members M,
feature diversity F; the super-convergence paper Table 1: schedule and steps), then success per task and split.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from bagbc.errors import UserError


@dataclass
class ReportConfig:
    """Write a Markdown report with plots comparing runs."""

    runs: Annotated[list[Path], tyro.conf.Positional]
    """Run folders (each with run.json, metrics.jsonl and eval/*/results.json)."""
    out: Path = Path("report")
    """Report folder (report.md and PNG plots)."""
    title: str = "bagbc report"
    """Report title."""


#: Knobs shown as table columns when they vary between runs: (label, getter).
KNOBS = [
    ("B", lambda r: r["resolved"]["batch_size"]),
    ("D", lambda r: "✓" if r["model_config"]["head_dropout"] > 0 else "✗"),
    ("M", lambda r: r["resolved"]["members"]),
    ("F", lambda r: "✓" if r["resolved"]["feature_diversity"] else "✗"),
    ("bootstrap", lambda r: "✓" if r["resolved"]["bootstrap"] else "✗"),
    ("schedule", lambda r: f"{r['resolved']['optimizer']}+{r['resolved']['schedule']}"),
    ("steps", lambda r: r["resolved"]["steps"]),
    ("model", lambda r: r["resolved"]["model_preset"]),
    ("tasks", lambda r: "+".join(d["task"] for d in r["datasets"])),
    ("augment", lambda r: "✓" if any(r["resolved"]["augment"].values()) else "✗"),
]


def load_run(path: Path) -> dict:
    path = Path(path)
    rj = path / "run.json"
    if not rj.exists():
        raise UserError(f"{path} is not a bagbc run folder (no run.json)")
    run = json.loads(rj.read_text())
    run["path"] = path
    run["name"] = path.name
    mf = path / "metrics.jsonl"
    run["metrics"] = [json.loads(l) for l in mf.read_text().splitlines() if l.strip()] if mf.exists() else []
    run["evals"] = []
    for res in sorted(path.glob("eval/*/results.json")):
        run["evals"].append(json.loads(res.read_text()))
    return run


def _plot_curves(runs: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    for r in runs:
        m = r["metrics"]
        if not m:
            continue
        steps = [x["step"] for x in m]
        line, = ax[0].plot(steps, [x["loss"] for x in m], label=f"{r['name']} train")
        val = [(x["step"], x["val_loss"]) for x in m if "val_loss" in x]
        if val:
            ax[0].plot(*zip(*val), "--", color=line.get_color(), label=f"{r['name']} validation")
        ax[1].plot(steps, [x["lr"] for x in m], color=line.get_color(), label=r["name"])
    ax[0].set_yscale("log")
    ax[0].set_xlabel("gradient step")
    ax[0].set_ylabel("MSE on standardised actions")
    ax[0].set_title("training and validation loss")
    ax[1].set_xlabel("gradient step")
    ax[1].set_ylabel("learning rate")
    ax[1].set_title("learning-rate schedule")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    plt.close(fig)
    files.append("curves.png")
    return files


def _plot_success(runs: list[dict], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []  # (run, env, split, object, success, n)
    for r in runs:
        for ev in r["evals"]:
            for split, s in ev["summary"]["splits"].items():
                for obj, o in s["objects"].items():
                    rows.append((r["name"], ev["env_id"], split, obj, o["success_once"], o["episodes"]))
    if not rows:
        return []
    labels = sorted({(env, split, obj) for _, env, split, obj, _, _ in rows})
    names = [r["name"] for r in runs if r["evals"]]
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(labels) * max(1, len(names)) / 2 + 3), 4.5))
    width = 0.8 / max(1, len(names))
    x = np.arange(len(labels))
    for i, name in enumerate(names):
        vals, errs = [], []
        for lab in labels:
            hit = [(s, n) for rn, env, sp, ob, s, n in rows if rn == name and (env, sp, ob) == lab]
            s, n = hit[0] if hit else (np.nan, 1)
            vals.append(s)
            errs.append(np.sqrt(s * (1 - s) / n) if hit else 0)  # binomial standard error
        ax.bar(x + i * width - 0.4 + width / 2, vals, width, yerr=errs, capsize=3, label=name)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{obj}\n({split})" if split != "all" else obj for _, split, obj in labels], fontsize=8,
                       rotation=30 if len(labels) > 6 else 0)
    ax.set_ylabel("success rate (success once; ± binomial s.e.)")
    ax.set_ylim(0, 1)
    ax.set_title("success per object: training vs unseen")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "success.png", dpi=110)
    plt.close(fig)
    return ["success.png"]


def _fmt(s: dict) -> str:
    if len(s.get("success_by_round", [])) > 1:
        return f"{s['success_mean']:.3f} ± {s['success_std']:.3f}"
    return f"{s['success_once']:.3f} ({s['episodes']} ep.)"


def comparison_table(runs: list[dict]) -> str:
    varying = [(label, get) for label, get in KNOBS if len({str(get(r)) for r in runs}) > 1] or KNOBS[:3]
    cols = sorted({(ev["env_id"], split) for r in runs for ev in r["evals"] for split in ev["summary"]["splits"]})
    head = ["#", "run"] + [l for l, _ in varying] + [f"{env} {split}".replace(" all", "") for env, split in cols]
    has_score = any("challenge_score" in ev["summary"] for r in runs for ev in r["evals"])
    if has_score:
        head.append("score")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, r in enumerate(runs, 1):
        cells = [str(i), r["name"]] + [str(get(r)) for _, get in varying]
        for env, split in cols:
            val = "–"
            for ev in r["evals"]:
                if ev["env_id"] == env and split in ev["summary"]["splits"]:
                    val = _fmt(ev["summary"]["splits"][split])
            cells.append(val)
        if has_score:
            sc = [ev["summary"]["challenge_score"] for ev in r["evals"] if "challenge_score" in ev["summary"]]
            cells.append(f"{np.mean(sc):.3f}" if sc else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def report(cfg: ReportConfig) -> Path:
    if not cfg.runs:
        raise UserError("give at least one run folder")
    runs = [load_run(p) for p in cfg.runs]
    out = Path(cfg.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create {out}: {e.strerror}") from None
    plots = _plot_curves(runs, out) + _plot_success(runs, out)
    md = [f"# {cfg.title}", ""]
    md += ["## Runs compared", "", comparison_table(runs), "",
           "Success is the share of evaluation episodes in which the task was solved at least once "
           "(mean ± std over evaluation seeds where there were several, else the episode count). "
           "Evaluation seeds never appear in the training data (checked by `bagbc eval`).", ""]
    md += ["## Per object", ""]
    for r in runs:
        for ev in r["evals"]:
            md.append(f"**{r['name']}** on {ev['env_id']} ({ev['max_steps']}-step limit, {ev['members']} member(s), "
                      f"{ev['timing']['steps_per_s']:.1f} env steps/s):")
            md.append("")
            md.append("| split | object | episodes | success once | success at end | return | ensemble disagreement |")
            md.append("|---|---|---|---|---|---|---|")
            for split, s in ev["summary"]["splits"].items():
                for obj, o in s["objects"].items():
                    md.append(f"| {split} | {obj} | {o['episodes']} | {o['success_once']:.3f} | {o['success_at_end']:.3f} | "
                              f"{o['return']:.1f} | {o['disagreement']:.4f} |")
            md.append("")
    md += ["## Training", ""]
    for r in runs:
        m = r["metrics"]
        if m:
            last = m[-1]
            val = f", validation loss {last['val_loss']:.4f}" if "val_loss" in last else ""
            md.append(f"- **{r['name']}**: {r['resolved']['members']} member(s) × {r['resolved']['steps']} steps, "
                      f"batch {r['resolved']['batch_size']}, {r['parameters_per_member']:,} parameters per member, "
                      f"final training loss {last['loss']:.4f}{val}, {last['samples_per_s']:.0f} samples/s on {r['device']}.")
    md.append("")
    for p in plots:
        md.append(f"![{p}]({p})")
        md.append("")
    (out / "report.md").write_text("\n".join(md))
    from bagbc.progress import console

    console.print(f"report -> {out / 'report.md'}")
    return out / "report.md"


COMMANDS = {"report": (ReportConfig, report)}
