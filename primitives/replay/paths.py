"""Files a cell names (recordings, zoom tables, camera_info) are relative to the cell file.

One rule in one place so every hardware backend resolves them the same way: a cell folder can be
moved or copied to another machine and still finds its files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def cell_relative(path: str | Path, ctx: Any) -> Path:
    """``path`` as given if absolute (or no cell file is known), else next to the cell file."""
    p = Path(str(path))
    base = getattr(ctx, "cell_path", None)
    return p if p.is_absolute() or base is None else Path(base).parent / p
