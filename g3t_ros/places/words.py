"""Retrieval words of ORB descriptors: a fixed bit-sampling LSH, no trained vocabulary.

Each descriptor (256 bits) gets ``TABLES`` words of ``BITS`` bits, word k being the descriptor's
bits at the fixed positions ``POSITIONS[k]`` (drawn once, without repetition across the tables, from
the seed ``WORD_SEED``: the words are part of the ``g3t/places`` contract).  Bit i of a descriptor
is ``(desc[i // 8] >> (7 - i % 8)) & 1`` (numpy's ``unpackbits`` order); word bit j is position
``POSITIONS[k, j]``.  Two descriptors at Hamming distance d share word k with probability
``(1 - d / 256) ** BITS``: 0.14 at d = 30 (a good ORB match), 1/65536 for random bits.
"""
from __future__ import annotations

import numpy as np

TABLES, BITS = 2, 16
WORD_SEED = 27
POSITIONS = np.random.default_rng(WORD_SEED).permutation(256)[: TABLES * BITS].reshape(TABLES, BITS)
_WEIGHTS = (1 << np.arange(BITS, dtype=np.uint32)).astype(np.uint32)


def words_of(desc: np.ndarray) -> np.ndarray:
    """(M, TABLES) uint16 words of (M, 32) uint8 ORB descriptors."""
    desc = np.ascontiguousarray(desc, dtype=np.uint8).reshape(-1, 32)
    bits = np.unpackbits(desc, axis=1)[:, POSITIONS].astype(np.uint32)  # (M, TABLES, BITS)
    return (bits @ _WEIGHTS).astype(np.uint16)


def hamming(desc_a: np.ndarray, desc_b: np.ndarray) -> np.ndarray:
    """(M,) Hamming distances of row-paired (M, 32) uint8 descriptors."""
    return np.unpackbits(np.bitwise_xor(desc_a, desc_b), axis=1).sum(axis=1, dtype=np.int64)
