"""The gauges: which part of a task a learner falls short at, the expert driving the rest."""

from __future__ import annotations

import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "cabinet_state_gauge.py"


def test_failure_modes_on_constructed_rollouts():
    sys.path.insert(0, str(SCRIPT.parent))
    from cabinet_failures import failure_mode

    assert failure_mode(True, 0.5, False, 0.0) == "ok"
    assert failure_mode(False, 0.2, False, 0.8) == "partial"  # pushed open without reaching the handle
    assert failure_mode(False, 0.04, True, 0.1) == "far"
    assert failure_mode(False, 0.01, False, 0.1) == "noclose"
    assert failure_mode(False, 0.01, True, 0.1) == "nopull"


def test_gauge_hands_the_chosen_part_of_the_action_to_the_expert():
    sys.path.insert(0, str(SCRIPT.parent))
    import numpy as np
    import torch
    from cabinet_failures import NEAR
    from cabinet_state_gauge import mixed

    class Scene:  # the tool 10 cm from the handle, then within NEAR of it, then away again
        def __init__(self):
            self.gaps = iter([0.1, NEAR / 2, 0.1])  # one read a step

        def read(self):
            return {"tcp_p": np.zeros(3), "handle": np.array([next(self.gaps), 0.0, 0.0])}

    learner = lambda obs: torch.zeros(1, 7)  # noqa: E731
    expert = lambda s: np.arange(1, 8, dtype=np.float32)  # noqa: E731
    assert mixed(learner, expert, Scene(), "none")(None).eq(0).all()
    got = mixed(learner, expert, Scene(), "translation")(None)[0]
    assert got[:3].tolist() == [1, 2, 3] and got[3:].eq(0).all()
    assert mixed(learner, expert, Scene(), "gripper")(None)[0].tolist() == [0] * 6 + [7]
    for part, before, after in (("approach", 1, 0), ("grasp", 0, 1)):  # the phase switch latches
        act = mixed(learner, expert, Scene(), part)
        steps = [bool(act(None)[0, 0]) for _ in range(3)]
        assert steps == [bool(before), bool(after), bool(after)], part


def test_chair_gauge_hands_the_chosen_part_to_the_expert_and_knows_a_hold():
    sys.path.insert(0, str(SCRIPT.parent))
    import numpy as np
    from chair_state_gauge import held, mixed_action

    learner, expert = np.zeros(20, np.float32), lambda: np.arange(1, 21, dtype=np.float32)
    assert not mixed_action(learner, expert, "none", True).any()
    assert np.flatnonzero(mixed_action(learner, expert, "gripper", False)).tolist() == [7]  # the left gripper
    assert np.flatnonzero(mixed_action(learner, expert, "arm", False)).tolist() == list(range(7))
    assert np.flatnonzero(mixed_action(learner, expert, "base", False)).tolist() == [17, 18, 19]
    assert mixed_action(learner, expert, "approach", False).all() and not mixed_action(learner, expert, "approach",
                                                                                        True).any()
    assert not mixed_action(learner, expert, "carry", False).any() and mixed_action(learner, expert, "carry",
                                                                                     True).all()
    assert not learner.any()  # the learner's own action is left as it was
    grip = np.array([1.0, 2.0, 0.9])
    at = grip - np.array([0.0, 0.0, 0.03])  # the tool where the expert grips: 3 cm below the edge

    def state(tool, finger):
        return {"grip": grip, "tcp_p": tool, "finger": finger}

    assert held(state(at, 0.03))  # closed on the back
    assert not held(state(at, 0.002))  # closed on nothing
    assert not held(state(at, 0.04))  # open
    assert not held(state(at + np.array([0.05, 0.0, 0.0]), 0.03))  # closed 5 cm away
