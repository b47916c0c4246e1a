"""Where the model runs: ``--device auto|cpu|cuda`` -> a ``torch.device``."""

from __future__ import annotations

from bagbc.errors import UserError


def select_device(name: str):
    """``auto``: CUDA when present, else the CPU; ``cuda`` without CUDA is a UserError."""
    import torch

    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda, but CUDA is not available here")
    return torch.device("cuda" if name == "cuda" or (name == "auto" and torch.cuda.is_available()) else "cpu")
