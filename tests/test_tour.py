"""The README's quick tour, command by command as written, at a tiny size."""

from __future__ import annotations

import shlex
from pathlib import Path

from conftest import TINY_MODEL, run_cli

#: What makes each tour command tiny: (option, the tour's value, the test's value). Every one must
#: still be in the tour (so that the tour and this test cannot drift apart unnoticed).
TINY = [("--episodes", "150", "2"), ("--steps", "2000", "3"), ("--episodes", "50", "1"), ("--max-steps", "100", "4")]


def tour_commands() -> list[list[str]]:
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = text.split("<!-- tour -->", 1)[1].split("<!-- /tour -->", 1)[0]
    body = block.split("```bash\n", 1)[1].split("```", 1)[0]
    return [shlex.split(line, comments=True) for line in body.splitlines() if line.strip()]


def test_the_quick_tour_runs_as_written(tmp_path, monkeypatch):
    cmds = tour_commands()
    assert all(c[0] == "bagbc" for c in cmds)
    seen = set()
    for c in cmds:
        for opt, tour, tiny in TINY:
            for i in range(len(c) - 1):
                if c[i] == opt and c[i + 1] == tour:
                    c[i + 1] = tiny
                    seen.add((opt, tour))
        if c[1] == "train":  # a model small enough for seconds, batch to match
            c += ["--batch-size", "8", *TINY_MODEL]
    assert seen == {(o, t) for o, t, _ in TINY}, "the tour no longer has the sizes this test shrinks"
    monkeypatch.chdir(tmp_path)
    for c in cmds:
        r = run_cli(*c[1:])
        assert r.returncode == 0, (c, r.stdout[-2000:], r.stderr[-2000:])
    # every run the report names was trained and evaluated; the report exists
    for run in ("runs/push1", "runs/push3"):
        assert (tmp_path / run / "model" / "model.safetensors").exists()
        assert list((tmp_path / run / "eval").glob("PushCube-v1-*/results.json"))
    assert (tmp_path / "report" / "report.md").exists() and (tmp_path / "data/push/frame_0.png").exists()
