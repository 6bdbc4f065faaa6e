"""The study digest: a hash of everything that determines a study's numbers and which cells it has.

It is the file's data after overrides, less the keys that change neither (device, chunk size, threads, name,
which pairs the report compares or against which reference, which instances run), with the SHA-256 of each data file the file names in
place of their paths, and the random generator. Every cell carries it, and a rerun into a folder holding the
same digest resumes there, so the same inputs must give the same digest, byte for byte, from one version of
torchins to the next.
"""
from __future__ import annotations

__all__ = ["EARLIER_GENERATORS", "UNHASHED", "random_generator", "study_digest"]

import copy
import hashlib
import json

from .. import rng

# keys that change neither the numbers nor which cells exist: left out of the study's digest
UNHASHED = (("device",), ("chunk_size",), ("threads",), ("name",), ("outputs", "compare"), ("outputs", "reference"),
           ("instances", "select"))


def random_generator(device: str) -> str:
    """Which generator draws the random numbers on `device`: one definition everywhere (`torchins.rng`), with or
    without the compiled kernels; results depend on it, so it is part of a study's digest."""
    return rng.GENERATOR


# the CPU generators of earlier versions (compiled xoshiro/ziggurat, numpy SFC64): a folder they wrote is refused
# with that reason, not as another configuration
EARLIER_GENERATORS = ("native", "numpy")


def study_digest(config: dict, hashes: dict, generator: str) -> str:
    """16 hex digits of SHA-256 over `config` (the file's data; `UNHASHED` keys dropped), the file digests
    `hashes` (path -> SHA-256; paths left out, so a moved file is the same study) and `generator`."""
    d = copy.deepcopy(config)
    for path in UNHASHED:
        node = d
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(path[-1], None)
    payload = json.dumps({"config": d, "files": sorted(hashes.values()), "generator": generator}, sort_keys=True,
                         default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]
