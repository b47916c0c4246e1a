"""The speed page (docs/results/speed.md) from a benchmark record (``--record`` of any benchmark or
of run.py): every measurement with its figures, grouped by benchmark, each with the command,
commit, machine and date that made it. ``python benchmarks/speed_page.py results/speed/speed.json
--page docs/results/speed.md``; never edited by hand (a test regenerates it)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

INTRO = """# Speed

What bagbc's stages cost, as its speed benchmarks (`benchmarks/`, `make bench`) measured them. Every
ratio compares two things measured side by side in one run (interleaved rounds, the best of each:
noise from other work only adds time), so a ratio holds where the absolute figures move with the
machine. Each row names the command that made it; `--record results/speed/speed.json` on that command
keeps its newest figures here, and `python benchmarks/speed_page.py results/speed/speed.json --page
docs/results/speed.md` writes this page from the record.
"""


def _figure(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def speed_page(record: dict) -> str:
    """The page's text for a record (``{"measurements": {name: {bench, figures, command, commit,
    machine, date}}}``)."""
    by_bench: dict[str, list[tuple[str, dict]]] = {}
    for name, m in sorted(record.get("measurements", {}).items()):
        by_bench.setdefault(m["bench"], []).append((name, m))
    lines = [INTRO]
    for bench in sorted(by_bench):
        doc = _first_line(bench)
        lines += [f"## {bench}", "", *([doc, ""] if doc else []),
                  "| measurement | figures | command | commit, date, machine |", "|---|---|---|---|"]
        for name, m in by_bench[bench]:
            figs = ", ".join(f"{k} {_figure(v)}" for k, v in m["figures"].items())
            lines.append(f"| {name} | {figs} | `{m['command']}` | {m['commit']}, {m['date']}, {m['machine']} |")
        lines.append("")
    return "\n".join(lines)


def _first_line(bench: str) -> str:
    """The benchmark's own one-paragraph summary (its module docstring's first paragraph)."""
    path = Path(__file__).resolve().parent / f"{bench}.py"
    try:
        text = path.read_text()
    except OSError:
        return ""
    if not text.startswith('"""'):
        return ""
    body = text[3:text.index('"""', 3)]
    return " ".join(body.split("\n\n")[0].split())


if __name__ == "__main__":
    import argparse

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
    from bagbc.files import write_text_atomic

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("record", type=Path, help="the benchmark record (JSON) to render")
    ap.add_argument("--page", type=Path, required=True, help="the page to write (Markdown)")
    args = ap.parse_args()
    try:
        rec = json.loads(args.record.read_text())
    except (OSError, ValueError) as e:
        sys.exit(f"error: cannot read the benchmark record {args.record}: {e}")
    write_text_atomic(args.page, speed_page(rec))
    print(f"wrote {args.page} ({len(rec.get('measurements', {}))} measurements)")
