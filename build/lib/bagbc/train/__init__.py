"""Training: data streams, augmentation, optimisation, checkpoints."""
