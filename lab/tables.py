"""Writing result tables: the same rows as markdown (for people) and CSV (for programs)."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> list[str]:
    """Lines of a markdown table."""
    return [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(str(cell) for cell in row) + " |" for row in rows),
    ]


def write_tables(
    stem: Path, title: list[str], header: Sequence[str], rows: Sequence[Sequence[object]]
) -> None:
    """`<stem>.md` (the `title` lines, then the table) and `<stem>.csv`."""
    with stem.with_suffix(".csv").open("w", newline="") as f:
        csv.writer(f).writerows([list(header), *rows])
    stem.with_suffix(".md").write_text(
        "\n".join([*title, "", *markdown_table(header, rows)]) + "\n"
    )
