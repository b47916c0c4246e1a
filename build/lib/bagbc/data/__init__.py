"""The point-cloud dataset: its on-disk format, the reader, and the bootstrap sampler."""

from bagbc.data.dataset import Dataset
from bagbc.data.sampler import BootstrapSampler

__all__ = ["Dataset", "BootstrapSampler"]
