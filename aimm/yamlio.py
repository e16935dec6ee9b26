"""Safe YAML loading that remembers where every value came from.

Why: a malformed task, cell, taught-data or dataset file must be reported as ``FILE:LINE:COL``.
PyYAML's SafeLoader knows the marks while composing; we keep them on the mappings and sequences
it builds (``LocDict`` / ``LocList``) so validators can point at the exact key or item.
Only ``yaml.SafeLoader`` semantics: no Python tags, ever.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import yaml

from aimm.errors import InputFileError, Problem


class LocDict(dict):
    """A dict that knows the (line, col) of itself and of each key (1-based)."""

    loc: tuple[int, int] = (0, 0)
    key_locs: dict[Any, tuple[int, int]]
    value_locs: dict[Any, tuple[int, int]]

    def loc_of(self, key: Any) -> tuple[int, int]:
        return self.key_locs.get(key, self.loc)

    def value_loc_of(self, key: Any) -> tuple[int, int]:
        return self.value_locs.get(key, self.loc_of(key))


class LocList(list):
    loc: tuple[int, int] = (0, 0)
    item_locs: list[tuple[int, int]]

    def loc_of(self, index: int) -> tuple[int, int]:
        try:
            return self.item_locs[index]
        except (IndexError, AttributeError):
            return self.loc


class _LocLoader(yaml.SafeLoader):
    pass


def _mark(node: yaml.Node) -> tuple[int, int]:
    return (node.start_mark.line + 1, node.start_mark.column + 1)


def _construct_mapping(loader: _LocLoader, node: yaml.MappingNode) -> LocDict:
    loader.flatten_mapping(node)
    out = LocDict()
    out.loc = _mark(node)
    out.key_locs = {}
    out.value_locs = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping", node.start_mark, "found unhashable key",
                key_node.start_mark) from None
        if key in out:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark)
        out[key] = loader.construct_object(value_node, deep=True)
        out.key_locs[key] = _mark(key_node)
        out.value_locs[key] = _mark(value_node)
    return out


def _construct_sequence(loader: _LocLoader, node: yaml.SequenceNode) -> LocList:
    out = LocList(loader.construct_object(child, deep=True) for child in node.value)
    out.loc = _mark(node)
    out.item_locs = [_mark(child) for child in node.value]
    return out


_LocLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_LocLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _construct_sequence)


def load_yaml(path: str | Path, text: str | None = None) -> Any:
    """Load a YAML file with locations. Syntax errors become ``InputFileError`` naming FILE:LINE:COL."""
    path = Path(path)
    if text is None:
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise InputFileError.at(path, "file not found") from None
        except UnicodeDecodeError as e:
            raise InputFileError.at(path, f"not UTF-8 text ({e.reason})") from None
        except OSError as e:
            raise InputFileError.at(path, f"cannot read: {e.strerror}") from None
    try:
        return yaml.load(text, Loader=_LocLoader)  # noqa: S506 - _LocLoader is a SafeLoader
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        line = mark.line + 1 if mark else None
        col = mark.column + 1 if mark else None
        msg = " ".join(str(x) for x in (e.context, e.problem) if x)
        raise InputFileError(Problem(str(path), line, col, f"YAML syntax: {msg}")) from None
    except yaml.YAMLError as e:
        raise InputFileError.at(path, f"YAML: {e}") from None


def loc(container: Any, key: Any = None) -> tuple[int | None, int | None]:
    """(line, col) of a key/index in a LocDict/LocList, or of the container itself."""
    if isinstance(container, (LocDict, LocList)):
        if key is None:
            return container.loc
        return container.loc_of(key)
    return (None, None)


def problem(path: str | Path, container: Any, key: Any, message: str) -> Problem:
    line, col = loc(container, key)
    return Problem(str(path), line, col, message)


def to_plain(obj: Any) -> Any:
    """Strip location wrappers (for dumping, hashing or comparing)."""
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj


def _new_file_mode(path: Path) -> int:
    """The mode a plain ``open(path, "w")`` would give: the old file's, else 0o666 minus umask.

    ``mkstemp`` creates 0600 files; renamed into place they would lock other operators out of
    the taught data and calibrations of a shared cell.
    """
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


def atomic_write_bytes(path: str | Path, data: bytes | bytearray | memoryview) -> None:
    """Write via a temp file in the same folder + fsync + rename: readers see old or new, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = _new_file_mode(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fchmod(f.fileno(), mode)
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)  # the rename itself survives a power cut
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """``atomic_write_bytes`` of UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def dump_yaml(data: Any) -> str:
    return yaml.safe_dump(to_plain(data), sort_keys=False, default_flow_style=None, width=100)
