"""Registers ``bagbc eval``."""

from bagbc.evaluate.evaluate import EvalConfig, evaluate

COMMANDS = {"eval": (EvalConfig, evaluate)}
