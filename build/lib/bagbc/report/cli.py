"""Registers ``bagbc report``."""

from bagbc.report.report import COMMANDS  # noqa: F401
