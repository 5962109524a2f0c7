"""Streaming reads of Parquet datasets for training: row groups on demand, a bounded shuffle window,
a bounded image cache; deterministic by (seed, position), so resumable anywhere.

**Order.** An epoch of ``n`` rows stored in row groups is visited as a *windowed shuffle*, the
random-access equivalent of a shuffle buffer of ``window`` row groups: epoch ``e`` permutes the
row groups (seed ``[seed, e]``), cuts the permuted list into windows of ``window`` groups, and
permutes the rows inside each window (seed ``[seed, e, w]``). Stream position ``p`` is row
``order(p)``: epoch ``p // n``, offset ``p % n``. Every epoch visits every row exactly once; at
any moment only one window's row groups are needed, so memory is bounded by ``window`` row groups
however large the dataset; and ``order(p)`` needs no history, so a run resumed at step ``k``
reads exactly what an uninterrupted one would have.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable, Hashable

import numpy as np


class LRU:
    """A dict of at most ``capacity`` entries, least recently used evicted first."""

    def __init__(self, capacity: int) -> None:
        self.capacity = max(1, int(capacity))
        self._d: OrderedDict[Hashable, Any] = OrderedDict()

    def get(self, key: Hashable, make: Callable[[], Any]) -> Any:
        if key in self._d:
            self._d.move_to_end(key)
            return self._d[key]
        value = make()
        self._d[key] = value
        if len(self._d) > self.capacity:
            self._d.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._d)


class WindowedOrder:
    """Stream position -> row index of a dataset of row groups (sizes ``group_rows``)."""

    def __init__(self, group_rows: list[int], window: int = 8, seed: int = 0) -> None:
        self.sizes = np.asarray(group_rows, dtype=np.int64)
        if self.sizes.size == 0 or self.sizes.min() < 0 or self.sizes.sum() == 0:
            raise ValueError("a windowed order needs at least one non-empty row group")
        self.starts = np.concatenate([[0], np.cumsum(self.sizes)[:-1]])
        self.n = int(self.sizes.sum())
        self.window = max(1, int(window))
        self.seed = int(seed)
        self._epochs = LRU(2)
        self._windows = LRU(2)

    def __len__(self) -> int:
        return self.n

    def _epoch(self, e: int) -> tuple[np.ndarray, np.ndarray]:
        """(permuted groups, cumulative rows at each window's end) of epoch ``e``."""
        def make():
            groups = np.random.default_rng([self.seed, e]).permutation(self.sizes.size)
            rows = self.sizes[groups]
            ends = np.cumsum([rows[i:i + self.window].sum() for i in range(0, groups.size, self.window)])
            return groups, ends
        return self._epochs.get(e, make)

    def _window_rows(self, e: int, w: int) -> np.ndarray:
        """The row indices of window ``w`` of epoch ``e``, in their shuffled order."""
        def make():
            groups, _ = self._epoch(e)
            members = groups[w * self.window:(w + 1) * self.window]
            rows = np.concatenate([np.arange(self.starts[g], self.starts[g] + self.sizes[g]) for g in members])
            return rows[np.random.default_rng([self.seed, e, w]).permutation(rows.size)]
        return self._windows.get((e, w), make)

    def __call__(self, p: int) -> int:
        if p < 0:
            raise ValueError(f"stream position {p} < 0")
        e, off = divmod(int(p), self.n)
        _, ends = self._epoch(e)
        w = int(np.searchsorted(ends, off, side="right"))
        base = int(ends[w - 1]) if w else 0
        return int(self._window_rows(e, w)[off - base])


class ParquetRows:
    """Random access to the rows of Parquet files by global index, one row group at a time: at
    most ``max_groups`` decoded row groups are held (least recently used evicted)."""

    def __init__(self, files: list[str | Path], columns: list[str], max_groups: int = 8) -> None:
        import pyarrow.parquet as pq

        self.files = [Path(f) for f in files]
        self.columns = list(columns)
        where: list[tuple[int, int]] = []
        sizes: list[int] = []
        for fi, f in enumerate(self.files):
            meta = pq.ParquetFile(f).metadata
            missing = set(self.columns) - set(meta.schema.names)
            if missing:
                raise ValueError(f"{f}: no column(s) {sorted(missing)}")
            for g in range(meta.num_row_groups):
                where.append((fi, g))
                sizes.append(meta.row_group(g).num_rows)
        self.group_where = where
        self.group_rows = sizes
        self.starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._groups = LRU(max_groups)
        self._handles = LRU(4)

    def __len__(self) -> int:
        return int(self.starts[-1])

    def _group(self, k: int) -> dict[str, list]:
        import pyarrow.parquet as pq

        fi, g = self.group_where[k]
        handle = self._handles.get(fi, lambda: pq.ParquetFile(self.files[fi]))
        table = handle.read_row_group(g, columns=self.columns)
        return {c: table.column(c).to_pylist() for c in self.columns}

    def row(self, i: int) -> dict[str, Any]:
        if not 0 <= i < len(self):
            raise IndexError(f"row {i} of {len(self)}")
        k = int(np.searchsorted(self.starts, i, side="right")) - 1
        cols = self._groups.get(k, lambda: self._group(k))
        r = int(i - self.starts[k])
        return {c: cols[c][r] for c in self.columns}
