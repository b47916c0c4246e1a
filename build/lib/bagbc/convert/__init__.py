"""Turning raw trajectories into point-cloud datasets."""
