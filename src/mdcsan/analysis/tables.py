"""Tables of the analysis commands: rows written as CSV, and printed as aligned text."""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def write_rows(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], path: Path) -> None:
    """Write ``rows`` (mappings holding at least ``columns``) to the CSV file ``path``, one column
    per name of ``columns``, in that order."""
    with Path(path).open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def aligned(header: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    """``header`` and the lines of ``body`` as text, each column right-aligned to its widest cell
    and the columns two spaces apart."""
    widths = [max(len(line[i]) for line in [header, *body]) for i in range(len(header))]
    return "\n".join("  ".join(cell.rjust(w) for cell, w in zip(line, widths, strict=True)) for line in [header, *body])


def markdown_table(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    """The lines of a Markdown table: ``header``, its rule, and one line per row of ``body``."""
    return ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |",
            *("| " + " | ".join(row) + " |" for row in body)]
