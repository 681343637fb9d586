"""Place retrieval: an inverted index of place words, scored by tf-idf cosine similarity.

Each entry is one place of one group (a robot, or an earlier session), under a key of the caller's
(e.g. the keyframe's stamp).  Its words (``words.words_of``: ``TABLES`` words per keypoint, of
``TABLES * 2**BITS`` possible terms, table k's word w being term ``k * 2**BITS + w``) make a term
count vector; a query scores every entry sharing a term with it by

    cos(q, e) = sum_t q_t e_t idf_t^2 / (|q idf| |e idf|),   idf_t = log(N / df_t),

N entries, df_t of them holding term t.  The postings live in one array sorted by term (searched
with ``searchsorted``) plus a tail of recent entries, merged in once it holds a tenth of the
sorted part; the entries' norms are taken at that merge (idf of at most ~10 % fewer entries, as a
fixed-vocabulary index's idf would be).  Entries of the querying group can be left out.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable

import numpy as np

from g3t_ros.places.words import BITS, TABLES

TERMS = TABLES << BITS
MERGE_FRACTION = 0.1  # the tail is merged into the sorted postings once it holds this fraction of them


@dataclass(frozen=True)
class Hit:
    group: str
    key: Hashable
    score: float


def terms_of(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unique terms int64, their counts float64) of (M, TABLES) uint16 words."""
    words = np.asarray(words, dtype=np.int64).reshape(-1, TABLES)
    terms = (words + (np.arange(TABLES, dtype=np.int64) << BITS)).reshape(-1)
    unique, counts = np.unique(terms, return_counts=True)
    return unique, counts.astype(np.float64)


class PlaceDatabase:
    """Places of several groups, retrieved by word similarity; see the module docstring."""

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self._groups: list[str] = []
        self._group_ids: dict[str, int] = {}
        self._entry_group = np.zeros(0, np.int64)  # group id of each entry
        self._keys: list[Hashable] = []
        self._index: dict[tuple[str, Hashable], int] = {}
        self._df = np.zeros(TERMS, np.int64)
        self._sorted = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64))  # term, entry, count
        self._norms = np.zeros(0, np.float64)  # of the entries in the sorted part
        self._tail: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (terms, entry, counts) per recent entry
        self._tail_size = 0

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, group_key: tuple[str, Hashable]) -> bool:
        return group_key in self._index

    def add(self, group: str, key: Hashable, words: np.ndarray) -> bool:
        """Index a place's (M, TABLES) words under (group, key); False (nothing done) when that
        entry exists already or the place has no words."""
        if (group, key) in self._index:
            return False
        terms, counts = terms_of(words)
        if terms.size == 0:
            return False
        entry = len(self._keys)
        self._index[(group, key)] = entry
        self._keys.append(key)
        group_id = self._group_ids.setdefault(group, len(self._group_ids))
        if group_id == len(self._groups):
            self._groups.append(group)
        self._entry_group = np.append(self._entry_group, group_id)
        self._df[terms] += 1
        self._tail.append((terms, np.full(terms.size, entry), counts))
        self._tail_size += terms.size
        if self._tail_size > MERGE_FRACTION * self._sorted[0].size:
            self._merge_tail()
        return True

    def _idf(self, terms: np.ndarray) -> np.ndarray:
        """idf of terms some entry holds (df > 0)."""
        return np.log(len(self) / self._df[terms])

    def _tail_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if len(self._tail) > 1:
            self._tail = [tuple(np.concatenate([t[k] for t in self._tail]) for k in range(3))]
        return self._tail[0]

    def _merge_tail(self) -> None:
        term, entry, count = (np.concatenate([self._sorted[k], self._tail_arrays()[k]]) for k in range(3))
        order = np.argsort(term, kind="stable")
        self._sorted = (term[order], entry[order], count[order])
        self._norms = np.sqrt(np.bincount(entry, weights=(count * self._idf(term)) ** 2, minlength=len(self)))
        self._tail, self._tail_size = [], 0

    def query(self, words: np.ndarray, top_k: int, exclude_group: str | None = None,
              min_score: float = 0.0) -> list[Hit]:
        """The ``top_k`` entries most similar to a place's words, best first, scores above
        ``min_score``, leaving out ``exclude_group``'s entries."""
        q_terms, q_counts = terms_of(words)
        q_terms, q_counts = q_terms[self._df[q_terms] > 0], q_counts[self._df[q_terms] > 0]  # terms nobody holds
        if q_terms.size == 0:
            return []
        q_idf = self._idf(q_terms)
        q_weight = q_counts * q_idf
        q_norm = float(np.linalg.norm(q_weight))
        if q_norm == 0.0:
            return []
        dots = np.zeros(len(self))
        term, entry, count = self._sorted
        lo, hi = np.searchsorted(term, q_terms, "left"), np.searchsorted(term, q_terms, "right")
        lengths = hi - lo
        if lengths.sum():
            rows = np.arange(int(lengths.sum())) + np.repeat(lo - np.concatenate(([0], np.cumsum(lengths)[:-1])),
                                                             lengths)
            dots += np.bincount(entry[rows], weights=np.repeat(q_weight * q_idf, lengths) * count[rows],
                                minlength=len(self))
        norms = np.zeros(len(self))
        norms[: self._norms.size] = self._norms
        if self._tail:  # recent entries, scored and normed with the current idf
            t_term, t_entry, t_count = self._tail_arrays()
            dense = np.zeros(TERMS)
            dense[q_terms] = q_weight * q_idf
            t_idf = self._idf(t_term)
            dots += np.bincount(t_entry, weights=dense[t_term] * t_count, minlength=len(self))
            norms += np.sqrt(np.bincount(t_entry, weights=(t_count * t_idf) ** 2, minlength=len(self)))
        with np.errstate(divide="ignore", invalid="ignore"):
            scores = np.where(norms > 0, dots / (np.where(norms > 0, norms, 1.0) * q_norm), 0.0)
        if exclude_group in self._group_ids:
            scores[self._entry_group == self._group_ids[exclude_group]] = -np.inf
        best = np.argsort(-scores, kind="stable")[:top_k]
        return [Hit(self._groups[self._entry_group[i]], self._keys[i], float(scores[i])) for i in best
                if scores[i] > min_score]
