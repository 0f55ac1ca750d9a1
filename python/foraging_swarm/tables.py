"""Columnar tables: every column a numpy array, named as the CSV files' headers. ``to_pandas()``
and ``to_arrow()`` convert when pandas or pyarrow is installed (neither is required)."""

import os

from . import _native


def _column(kind, data):
    import numpy as np

    if kind == "f8":
        return np.frombuffer(data, dtype="<f8")
    if kind == "i8":
        return np.frombuffer(data, dtype="<i8")
    return np.array(data, dtype=str)


class Table:
    """Named columns of equal length (numpy arrays). ``t["time_s"]`` is a column,
    ``t.columns`` their names, ``len(t)`` the rows."""

    __slots__ = ("_cols",)

    def __init__(self, columns):
        self._cols = dict(columns)
        lengths = {len(v) for v in self._cols.values()}
        if len(lengths) > 1:
            raise ValueError(f"columns of different lengths: {sorted(lengths)}")

    @classmethod
    def _from_native(cls, cols):
        return cls((name, _column(kind, data)) for name, kind, data in cols)

    @property
    def columns(self):
        return list(self._cols)

    def __getitem__(self, name):
        return self._cols[name]

    def __contains__(self, name):
        return name in self._cols

    def __len__(self):
        return len(next(iter(self._cols.values()))) if self._cols else 0

    def __eq__(self, other):
        import numpy as np

        if not isinstance(other, Table) or self.columns != other.columns:
            return NotImplemented if not isinstance(other, Table) else False
        for name in self.columns:
            a, b = self[name], other[name]
            if a.dtype.kind == "f" and b.dtype.kind == "f":
                if not np.array_equal(a, b, equal_nan=True):
                    return False
            elif not np.array_equal(a, b):
                return False
        return True

    def to_dict(self):
        """The columns as a dict of numpy arrays."""
        return dict(self._cols)

    def to_pandas(self):
        """A pandas DataFrame (needs pandas)."""
        import pandas as pd

        return pd.DataFrame(self._cols)

    def to_arrow(self):
        """A pyarrow Table (needs pyarrow)."""
        import pyarrow as pa

        return pa.table(self._cols)

    def with_column(self, name, values, first=False):
        """A new table with one more column."""
        items = list(self._cols.items())
        items.insert(0 if first else len(items), (name, values))
        return Table(items)

    @staticmethod
    def concat(tables, key=None, keys=None):
        """The rows of several tables with the same columns; with ``key``, a first column of
        that name holding ``keys[i]`` on the rows of table i."""
        import numpy as np

        tables = list(tables)
        if not tables:
            return Table({})
        cols = {}
        if key is not None:
            cols[key] = np.concatenate(
                [np.full(len(t), k) for t, k in zip(tables, keys)]) if tables else np.array([])
        for name in tables[0].columns:
            cols[name] = np.concatenate([t[name] for t in tables])
        return Table(cols)

    def __repr__(self):
        return f"Table({len(self)} rows: {', '.join(self.columns)})"


def read_table(path):
    """A CSV file the tools write (``runs.csv``, ``trips.csv``, ``trace.csv``, a study's
    ``runs.csv``) as a :class:`Table`: integer columns as int64, numeric ones as float64
    (empty cells NaN), the rest as text."""
    return Table._from_native(_native.read_csv(os.fspath(path)))


def csv_table(text):
    """CSV text as a :class:`Table` (as :func:`read_table`)."""
    return Table._from_native(_native.csv_text_columns(text))


__all__ = ["Table", "read_table", "csv_table"]
