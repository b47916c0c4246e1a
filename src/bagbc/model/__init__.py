"""The policy: PointNet+Transformer learners held as one stacked ensemble."""

from bagbc.model.config import PRESETS, ModelConfig, preset
from bagbc.model.ensemble import Ensemble

__all__ = ["ModelConfig", "PRESETS", "preset", "Ensemble"]
