"""Registers ``bagbc sweep``."""

from bagbc.scale.sweep import COMMANDS  # noqa: F401
