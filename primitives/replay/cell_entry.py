"""What a hardware backend reads from its entry in a cell file, checked the same way everywhere.

Why one module: a typo in a cell file (``hots:`` for ``host:``) must be reported as
FILE:LINE:COL before anything connects, not as a KeyError from deep inside a backend; and files
a cell names (recordings, zoom tables, camera_info) are relative to the cell file, so a cell
folder can be copied to another machine and still finds its files.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

# keys the cell loader itself reads from every device entry
COMMON_KEYS = {"kind", "backend", "description", "mount", "pose", "calibrated_pose", "name"}


def cell_relative(path: str | Path, ctx: Any) -> Path:
    """``path`` as given if absolute (or no cell file is known), else next to the cell file."""
    p = Path(str(path))
    base = getattr(ctx, "cell_path", None)
    return p if p.is_absolute() or base is None else Path(base).parent / p


def fields(config: Any, ctx: Any, allowed: Iterable[str]) -> Any:
    """A ``FieldReader`` on the device entry, unknown keys already reported."""
    from aimm.cell import FieldReader

    name = getattr(getattr(ctx, "device", None), "name", None) or "device"
    f = FieldReader(config, getattr(ctx, "cell_path", "cell"), f"devices.{name}")
    f.check_unknown(COMMON_KEYS | set(allowed))
    return f


def device_name(config: Any, ctx: Any, default: str) -> str:
    return str(config.get("name") or getattr(getattr(ctx, "device", None), "name", None) or default)
