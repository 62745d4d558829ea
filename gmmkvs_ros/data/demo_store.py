"""Where the recorder keeps demonstration bags, and how unfinished ones are restored.

Layout under ``demo_dir``::

    demo_dir/demo_0001/              finished bags (metadata.yaml + demo_0001_0.mcap)
    demo_dir/.partial/demo_0002/     the bag being written (or left by a crash)

A bag is written in ``.partial/`` and moved into place with one ``os.replace`` when it
is closed, so a bag directly under ``demo_dir`` is always complete. A bag still under
``.partial/`` is *partial*: :func:`recover_partials` rebuilds it with
:func:`gmmkvs_ros.data.bag_recovery.recover_bag` and moves it into place. No ROS imports here:
the ``gmmkvs`` CLI uses this module too.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gmmkvs_ros.data.bag_metadata import BagError, find_partial_bags
from gmmkvs_ros.data.bag_recovery import RecoveryReport, recover_bag
from gmmkvs_ros.data.fileio import fsync_dir
from gmmkvs_ros.errors import DataError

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
    "final_place",
    "list_partials",
    "recover_partials",
]

STAGING = ".partial"
_NAME_PART = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_PREFIX = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


class DemoPathError(DataError, ValueError):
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
    fsync_dir(final.parent)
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


def _staging_folders(root: Path) -> list[Path]:
    """The recorder staging folders at or below ``root`` (``root`` itself if it is one)."""
    found = [root] if root.name == STAGING and root.is_dir() else []
    found += sorted(p for p in root.rglob(STAGING) if p.is_dir())
    return found


def _staging_of(bag: Path) -> Path | None:
    """The staging folder ``bag`` was written in (its nearest ``.partial`` ancestor)."""
    for parent in bag.parents:
        if parent.name == STAGING:
            return parent
    return None


def list_partials(demo_dir: str | os.PathLike) -> list[Path]:
    """Bags at or below ``demo_dir`` that are not complete or not in place, sorted.

    That is every partial bag (data but no ``metadata.yaml``, staged or not) and every
    complete bag still inside a ``.partial`` staging folder (closed but never moved).
    """
    root = Path(demo_dir).expanduser()
    if not root.is_dir():
        return []
    found = set(find_partial_bags(root))
    for staging in _staging_folders(root):
        for meta in staging.rglob("metadata.yaml"):
            found.add(meta.parent)  # closed but never moved into place
    return sorted(found)


def final_place(bag: str | os.PathLike) -> Path:
    """Where ``bag`` belongs once complete: out of its staging folder, never over a bag.

    A bag outside a staging folder stays where it is. A staged bag
    ``X/.partial/REL`` goes to ``X/REL``, or ``X/REL_recovered`` (then
    ``_recovered_2``, ...) when that name is taken.
    """
    bag = Path(bag)
    staging = _staging_of(bag)
    if staging is None:
        return bag
    rel = bag.relative_to(staging)
    final = staging.parent / rel
    n = 1
    while final.exists():
        final = staging.parent / rel.parent / (f"{rel.name}_recovered" + (f"_{n}" if n > 1 else ""))
        n += 1
    return final


@dataclass
class RecoveredBag:
    """What :func:`recover_partials` did (or, with ``dry_run``, would do) with one bag.

    ``ok`` means the bag is complete and in its final place ``final``. ``error`` is set
    when an I/O step failed (rebuilding, renaming or moving), as opposed to a bag whose
    content cannot be recovered (``ok`` False, ``error`` None, the reason in ``notes``).
    ``report`` is the :class:`~gmmkvs_ros.data.bag_recovery.RecoveryReport` of the rebuild.
    """

    partial: str
    final: str | None
    ok: bool
    messages: int = 0
    action: str = ""
    notes: list[str] = field(default_factory=list)
    error: str | None = None
    report: RecoveryReport | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable view (without ``report``)."""
        d = dict(vars(self))
        d.pop("report")
        d["notes"] = list(self.notes)
        return d


_DATA_SUFFIX = re.compile(r"^(_\d+)?\.")


def _rename_data_files(bag: Path, old: str, new: str, fsync: bool) -> None:
    """Keep the rosbag2 naming NAME/NAME_0.mcap when a bag gets another name.

    The data files listed in metadata.yaml, their ``.truncated`` backups and the
    metadata itself follow the new name.
    """
    import yaml

    if old == new:
        return
    meta_path = bag / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
    info = meta["rosbag2_bagfile_information"]
    mapping = {rel: new + rel[len(old):] for rel in info.get("relative_file_paths") or []
               if rel.startswith(old) and _DATA_SUFFIX.match(rel[len(old):])}
    for src, dst in mapping.items():
        os.replace(bag / src, bag / dst)
        backup = bag / (src + ".truncated")
        if backup.exists():
            os.replace(backup, bag / (dst + ".truncated"))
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


def _recover_one(bag: Path, *, fsync: bool, keep_original: bool) -> RecoveredBag:
    item = RecoveredBag(partial=str(bag), final=None, ok=False)
    try:
        report = recover_bag(bag, keep_original=keep_original, fsync=fsync)
    except BagError as err:
        item.notes.append(str(err))
        return item
    except OSError as err:
        item.error = f"cannot rebuild {bag}: {err}"
        item.notes.append(item.error)
        return item
    item.report = report
    item.ok, item.messages, item.action = report.ok, report.messages, report.action
    item.notes.extend(report.notes)
    if not report.ok:
        return item
    final = final_place(bag)
    if final != bag:
        if final.name != bag.name:
            item.notes.append(f"{final.with_name(bag.name)} exists; recovered as {final.name}")
        try:
            _rename_data_files(bag, bag.name, final.name, fsync)
            finalize(bag, final)
        except (OSError, DemoPathError) as err:
            item.ok = False
            item.error = (f"cannot move {bag} to {final}: {err}" if report.action == "none" else
                          f"{bag} was repaired but could not be moved to {final}: {err}")
            item.notes.append(item.error)
            return item
    item.final = str(final)
    return item


def recover_partials(demo_dir: str | os.PathLike, *, fsync: bool = True,
                     keep_original: bool = False, dry_run: bool = False) -> list[RecoveredBag]:
    """Rebuild every partial bag at or below ``demo_dir`` and move staged ones into place.

    Every bag of :func:`list_partials` is rebuilt with
    :func:`~gmmkvs_ros.data.bag_recovery.recover_bag` (a complete one is left as it is) and, if
    it sits in a ``.partial`` staging folder (nested ones too), moved to
    :func:`final_place`: same name, or ``_recovered`` (then ``_recovered_2``, ...)
    appended if that name is taken, with its data files renamed to match. Bags outside
    staging are repaired where they are. Empty folders left in staging (a recorder
    killed before its first message, or everything moved out) are removed, the staging
    folder too. Failures are reported per bag; the others are still recovered.

    Parameters
    ----------
    demo_dir : str or Path
        The recorder's demo_dir, a bag, or any folder searched recursively.
    fsync : bool, default True
    keep_original : bool, default False
        Keep each cut data file as ``<file>.truncated`` beside the rebuilt one.
    dry_run : bool, default False
        Change nothing; each result says where the bag would go (``final``) and
        ``action`` is ``"would move"`` (complete, staged) or ``"would rebuild"``.
    """
    root = Path(os.path.abspath(Path(demo_dir).expanduser()))
    results: list[RecoveredBag] = []
    for bag in list_partials(root):
        if dry_run:
            complete = (bag / "metadata.yaml").is_file()
            results.append(RecoveredBag(partial=str(bag), final=str(final_place(bag)), ok=True,
                                        action="would move" if complete else "would rebuild"))
            continue
        results.append(_recover_one(bag, fsync=fsync, keep_original=keep_original))
    if not dry_run:
        for staging in _staging_folders(root):
            _remove_empty_folders(staging, keep=root)
    return results


def _remove_empty_folders(staging: Path, keep: Path) -> None:
    # deepest first: a folder emptied by removing its children goes too
    for d in sorted((p for p in staging.rglob("*") if p.is_dir()), reverse=True) + [staging]:
        if d == keep:
            continue
        try:
            d.rmdir()
        except OSError:
            pass  # not empty (or already gone)
