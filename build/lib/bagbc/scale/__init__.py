"""Scaling out with Ray: ensemble members across workers, sweeps of training + evaluation."""
