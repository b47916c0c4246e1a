"""Evaluation: roll policies out in the simulator and measure success."""
