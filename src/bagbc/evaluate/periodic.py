"""Evaluation during training (the super-convergence paper §2 tracks reward and success on 40 trials as it trains)."""

from __future__ import annotations

from bagbc.evaluate.evaluate import evaluate_model


class PeriodicEval:
    def __init__(self, meta: dict, episodes: int, device, seed: int = 0):
        self.meta, self.episodes, self.device = meta, episodes, device
        self.round = 100 + seed  # seeds apart from the final evaluation's

    def __call__(self, model) -> dict:
        was = model.training
        model.eval()
        res = evaluate_model(model, self.meta, self.meta["tasks"][0], "all", self.episodes, [self.round],
                             device=self.device, label="periodic eval")
        model.train(was)
        split = next(iter(res["summary"]["splits"].values()))
        return {"eval_success": split["success_once"], "eval_return": split["return"]}
