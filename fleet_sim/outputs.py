"""Writing tables: CSV where they are small or asked for, Parquet where they are big.

A large run's interval table has millions of rows; as CSV it costs seconds and
tens of megabytes, as Parquet (columnar, compressed, with the repeated strings
dictionary-encoded) a fraction of both. pandas reads either:
``pandas.read_parquet("intervals.parquet")``.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

__all__ = ["FORMATS", "CSV_ROWS", "write_table"]

FORMATS = ("auto", "csv", "parquet")
CSV_ROWS = 200_000
"""``auto`` writes CSV up to this many rows, Parquet beyond."""


def write_table(table: pd.DataFrame, folder: Path, stem: str, form: str = "auto") -> Path:
    """Write ``table`` as ``folder/stem.csv`` or ``folder/stem.parquet``; returns the path.

    ``form``: ``"csv"``, ``"parquet"``, or ``"auto"`` (CSV up to :data:`CSV_ROWS` rows).
    Any file of the other form left by an earlier run is removed, so a folder never
    holds two versions of one table.
    """
    if form not in FORMATS:
        raise ValueError(f"form must be one of {FORMATS}, got {form!r}")
    if form == "auto":
        form = "csv" if len(table) <= CSV_ROWS else "parquet"
    path = Path(folder) / f"{stem}.{form}"
    other = Path(folder) / f"{stem}.{'parquet' if form == 'csv' else 'csv'}"
    if form == "csv":
        table.to_csv(path, index=False)
    else:
        strings = {c: "category" for c in table.columns if pd.api.types.is_string_dtype(table[c])}
        table.astype(strings).to_parquet(path, index=False, compression="zstd")
    other.unlink(missing_ok=True)
    return path
