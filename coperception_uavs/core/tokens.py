"""Deterministic nuScenes tokens: 32-hex digests of (seed, table, key), never uuid4."""

import hashlib


def make_token(seed: int, table: str, *key: object) -> str:
    """Token for one record of ``table`` identified by ``key`` within a dataset of ``seed``."""
    text = "\x1f".join([str(seed), table, *(str(k) for k in key)])
    return hashlib.blake2b(text.encode("utf-8"), digest_size=16).hexdigest()
