"""Plain-text tables, as the CLI and the dry run print them."""
from __future__ import annotations


def table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    """`rows` as aligned columns; `columns` are (key, title) pairs."""
    widths = [max(len(title), *(len(str(r[key])) for r in rows)) for key, title in columns]
    lines = ["  ".join(t.ljust(w) for (_, t), w in zip(columns, widths))]
    lines += ["  ".join(str(r[k]).ljust(w) for (k, _), w in zip(columns, widths))
              for r in rows]
    return "\n".join(lines)
