"""The policy: bagbc's learners, each family held as one stacked ensemble.

Two families (``ModelConfig.family``), chosen by the data's observation mode: the
PointNet+Transformer of point clouds (:class:`Ensemble`) and the MLP of ManiSkill3's state vector
(:class:`StateMLP`). Both act alike (:meth:`~bagbc.model.base.StackedModel.act`: the members'
mean action, each member's, their spread); ``model.inputs`` names the frame arrays each reads.
"""

from bagbc.model.base import StackedModel
from bagbc.model.config import PRESETS, ModelConfig, preset
from bagbc.model.ensemble import Ensemble
from bagbc.model.mlp import StateMLP

#: The class of each model family (``ModelConfig.family``).
FAMILIES: dict[str, type[StackedModel]] = {"pointnet-transformer": Ensemble, "mlp": StateMLP}


def make_model(cfg: ModelConfig) -> StackedModel:
    """A fresh model of ``cfg``'s family."""
    return FAMILIES[cfg.family](cfg)


__all__ = ["ModelConfig", "PRESETS", "preset", "Ensemble", "StateMLP", "StackedModel", "FAMILIES", "make_model"]
