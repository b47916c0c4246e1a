"""The disagreement warning at a fixed horizon: free of the length confound that whole-episode
spread carries."""

from bagbc.evaluate.warning import failure_warning


def _ep(success: bool, early: float, late: float, length: int) -> dict:
    return {"success_once": success, "spread": [early] * 20 + [late] * (length - 20)}


def test_whole_episode_spread_is_confounded_by_length_and_the_fixed_horizon_is_not():
    # the same early spread for all; failures run long and drift apart late: length explains it all
    eps = [_ep(True, 0.1, 0.1, 40) for _ in range(5)] + [_ep(False, 0.1, 0.5, 300) for _ in range(5)]
    w = failure_warning(eps)
    assert w["auroc_mean_spread"] == 1.0 and w["auroc_length"] == 1.0
    assert w["auroc_first_steps_spread"] == 0.5 and w["episodes_at_horizon"] == 10


def test_the_fixed_horizon_sees_an_early_signal():
    eps = [_ep(True, 0.1, 0.1, 60) for _ in range(4)] + [_ep(False, 0.3, 0.3, 60) for _ in range(4)]
    eps.append({"success_once": True, "spread": [0.9] * 5})  # succeeded before the horizon: left out
    w = failure_warning(eps)
    assert w["auroc_first_steps_spread"] == 1.0 and w["episodes_at_horizon"] == 8
    assert w["auroc_length"] < 1.0
