"""Registers ``bagbc train``."""

from bagbc.train.config import TrainConfig
from bagbc.train.loop import train

COMMANDS = {"train": (TrainConfig, train)}
