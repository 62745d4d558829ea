"""Where the recorder keeps demonstration bags, and how unfinished ones are restored.

Layout under ``demo_dir``::

    demo_dir/demo_0001/              finished bags (metadata.yaml + demo_0001_0.mcap)
    demo_dir/.partial/demo_0002/     the bag being written (or left by a crash)

A bag is written in ``.partial/`` and moved into place with one ``os.replace`` when it
is closed, so a bag directly under ``demo_dir`` is always complete. A bag still under
``.partial/`` is *partial*: :func:`recover_partials` rebuilds it with
:func:`gmmkvs_ros.core.bag.recover_bag` and moves it into place. No ROS imports here:
the ``gmmkvs`` CLI uses this module too.
"""
from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gmmkvs_ros.core.bag import BagError, find_partial_bags, recover_bag

__all__ = [
    "STAGING",
    "DemoPathError",
    "RecoveredBag",
    "check_demo_name",
    "check_prefix",
    "next_demo_name",
    "resolve_demo_path",
    "staging_path",
    "finalize",
    "list_partials",
    "recover_partials",
]

STAGING = ".partial"
_NAME_PART = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_PREFIX = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


class DemoPathError(ValueError):
    """A demonstration name or path would leave ``demo_dir`` or is not a valid name."""


def check_demo_name(name: str) -> str | None:
    """Why ``name`` is not a valid bag name relative to demo_dir (None if it is).

    Names are relative paths of plain parts (letters, digits, ``_ . -``; no ``..``,
    no leading ``/`` or ``~``, no hidden parts), so nothing can escape demo_dir.
    """
    if not name:
        return None
    if name.startswith(("/", "~")) or "\\" in name:
        return f"demo_name {name!r} must be relative to demo_dir (no leading '/' or '~')"
    parts = name.split("/")
    for part in parts:
        if part in ("", ".", ".."):
            return f"demo_name {name!r} may not contain empty, '.' or '..' parts: it must stay inside demo_dir"
        if not _NAME_PART.match(part):
            return (f"demo_name {name!r}: part {part!r} may only use letters, digits, '_', '.', '-' "
                    "and may not start with '.'")
    return None


def check_prefix(prefix: str) -> str | None:
    """Why ``prefix`` is not a valid automatic name prefix (None if it is)."""
    if not _PREFIX.match(prefix or ""):
        return (f"name_prefix {prefix!r} must be letters, digits, '_' or '-' (no path "
                "separators), e.g. 'demo'")
    return None


def resolve_demo_path(demo_dir: str | os.PathLike, name: str) -> Path:
    """Absolute final path of bag ``name`` under ``demo_dir``; symlinks may not lead out.

    Raises
    ------
    DemoPathError
        ``name`` is invalid or resolves outside ``demo_dir``.
    """
    problem = check_demo_name(name) or (None if name else "demo_name is empty")
    if problem:
        raise DemoPathError(problem)
    root = Path(demo_dir).expanduser().resolve()
    target = (root / name).resolve()
    if target != root and root not in target.parents:
        raise DemoPathError(f"{name!r} resolves to {target}, outside demo_dir {root}; choose another name")
    return root / name


def staging_path(demo_dir: str | os.PathLike, name: str) -> Path:
    """Where bag ``name`` is written before it is complete."""
    return Path(demo_dir).expanduser().resolve() / STAGING / name


_NUMBERED = re.compile(r"^(?P<prefix>.+)_(?P<num>\d+)$")


def next_demo_name(demo_dir: str | os.PathLike, prefix: str = "demo") -> str:
    """``<prefix>_NNNN`` numbered one past the highest existing (finished or partial) bag."""
    root = Path(demo_dir).expanduser()
    highest = 0
    for folder in (root, root / STAGING):
        if not folder.is_dir():
            continue
        for entry in folder.iterdir():
            m = _NUMBERED.match(entry.name)
            if m and m.group("prefix") == prefix:
                highest = max(highest, int(m.group("num")))
    return f"{prefix}_{highest + 1:04d}"


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def finalize(staged: str | os.PathLike, final: str | os.PathLike) -> Path:
    """Move a closed bag from the staging area to its final place (one rename).

    Raises
    ------
    DemoPathError
        ``final`` exists already (bags are never overwritten).
    """
    staged, final = Path(staged), Path(final)
    if final.exists():
        raise DemoPathError(f"{final} exists already; bags are never overwritten")
    final.parent.mkdir(parents=True, exist_ok=True)
    os.replace(staged, final)
    _fsync_dir(final.parent)
    _prune_empty(staged.parent, stop=_staging_root(staged))
    return final


def _staging_root(p: Path) -> Path:
    for parent in [p, *p.parents]:
        if parent.name == STAGING:
            return parent
    return p.parent


def _prune_empty(folder: Path, stop: Path) -> None:
    # remove empty sub-folders left in the staging area by nested names (a/b/demo)
    while folder != stop and stop in folder.parents:
        try:
            folder.rmdir()
        except OSError:
            return
        folder = folder.parent


def list_partials(demo_dir: str | os.PathLike) -> list[Path]:
    """Bags of ``demo_dir`` that are not complete (staged or without metadata.yaml)."""
    root = Path(demo_dir).expanduser()
    if not root.is_dir():
        return []
    found = set(find_partial_bags(root))
    staging = root / STAGING
    if staging.is_dir():
        for meta in staging.rglob("metadata.yaml"):
            found.add(meta.parent)  # closed but never moved into place
    return sorted(found)


@dataclass
class RecoveredBag:
    """What :func:`recover_partials` did with one partial bag."""

    partial: str
    final: str | None
    ok: bool
    messages: int = 0
    action: str = ""
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable view."""
        return dict(vars(self))


def _rename_data_files(bag: Path, old: str, new: str, fsync: bool) -> None:
    """Keep the rosbag2 naming NAME/NAME_0.mcap when a bag gets another name."""
    import yaml

    meta_path = bag / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
    info = meta["rosbag2_bagfile_information"]
    mapping = {rel: new + rel[len(old):] for rel in info.get("relative_file_paths") or []
               if rel.startswith(old)}
    for src, dst in mapping.items():
        os.replace(bag / src, bag / dst)
    info["relative_file_paths"] = [mapping.get(r, r) for r in info.get("relative_file_paths") or []]
    for f in info.get("files") or []:
        f["path"] = mapping.get(f.get("path"), f.get("path"))
    tmp = bag / ".metadata.yaml.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        yaml.safe_dump(meta, fh, default_flow_style=False, sort_keys=False)
        fh.flush()
        if fsync:
            os.fsync(fh.fileno())
    os.replace(tmp, meta_path)


def recover_partials(demo_dir: str | os.PathLike, *, fsync: bool = True) -> list[RecoveredBag]:
    """Rebuild every partial bag under ``demo_dir`` and move staged ones into place.

    A staged bag keeps its name; if that name is taken, ``_recovered`` (then
    ``_recovered_2``, ...) is appended and its data files are renamed to match. Empty staged folders (killed before the first
    message) are removed. Unrecoverable bags are left where they are and reported.
    """
    root = Path(demo_dir).expanduser().resolve()
    results: list[RecoveredBag] = []
    staging = root / STAGING
    for bag in list_partials(root):
        item = RecoveredBag(partial=str(bag), final=None, ok=False)
        try:
            report = recover_bag(bag, keep_original=False, fsync=fsync)
        except BagError as err:
            item.notes.append(str(err))
            results.append(item)
            continue
        item.ok, item.messages, item.action = report.ok, report.messages, report.action
        item.notes.extend(report.notes)
        if report.ok and staging in bag.parents:
            rel = bag.relative_to(staging)
            final = root / rel
            n = 1
            while final.exists():
                final = root / rel.parent / (f"{rel.name}_recovered" + (f"_{n}" if n > 1 else ""))
                n += 1
            if final.name != bag.name:
                item.notes.append(f"{root / rel} exists; recovered as {final.name}")
                _rename_data_files(bag, bag.name, final.name, fsync)
            finalize(bag, final)
            item.final = str(final)
        elif report.ok:
            item.final = str(bag)
        results.append(item)
    if staging.is_dir():
        for d in sorted(staging.rglob("*"), reverse=True):
            if d.is_dir() and not any(d.iterdir()):
                shutil.rmtree(d, ignore_errors=True)
    return results
