"""Shards: WebDataset tars of samples (one per variant), written deterministically."""
from artgen.shards.tar import read_tar, sample_sha256, write_tar

__all__ = ["read_tar", "sample_sha256", "write_tar"]
