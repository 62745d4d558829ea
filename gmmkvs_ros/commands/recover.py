"""``gmmkvs recover DIR``: rebuild every partial bag under DIR (a writer was killed).

A partial bag is a directory holding its MCAP data file but no ``metadata.yaml``.  The
recorder stages bags as ``DEMO_DIR/.partial/NAME`` and moves them to ``DEMO_DIR/NAME``
when they are complete; a recovered staged bag is moved there too (``NAME_recovered``
if that name is taken).  Complete bags are never touched.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

NAME = "recover"
HELP = ("Rebuild partial bags left by a killed recorder (truncated MCAP, no metadata.yaml): "
        "every partial bag at or under DIR.")

STAGING = ".partial"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dirs", nargs="+", type=Path, metavar="DIR",
                        help="a bag directory or a folder searched recursively for partial bags")
    parser.add_argument("--no-backup", action="store_true",
                        help="do not keep the cut data file as NAME_0.mcap.truncated")
    parser.add_argument("--dry-run", action="store_true", help="list the partial bags, change nothing")
    parser.add_argument("--json", action="store_true", help="print one JSON report per bag")


def _final_place(bag: Path) -> Path:
    """Where a recovered bag belongs: staged bags leave the recorder's staging folder."""
    if bag.parent.name != STAGING:
        return bag
    dest = bag.parent.parent / bag.name
    k = 1
    while dest.exists():
        dest = bag.parent.parent / (f"{bag.name}_recovered" + (f"_{k}" if k > 1 else ""))
        k += 1
    return dest


def _rename_data_files(bag: Path, old: str, new_name: str) -> None:
    """Keep the ros2 naming NAME/NAME_0.mcap after a directory rename (metadata too)."""
    import yaml

    if old == new_name:
        return
    meta_path = bag / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
    info = meta["rosbag2_bagfile_information"]
    mapping = {}
    for rel in info.get("relative_file_paths") or []:
        if rel.startswith(old):
            mapping[rel] = new_name + rel[len(old):]
    for src, dst in mapping.items():
        os.replace(bag / src, bag / dst)
        trunc = bag / (src + ".truncated")
        if trunc.exists():
            os.replace(trunc, bag / (dst + ".truncated"))
    info["relative_file_paths"] = [mapping.get(r, r) for r in info["relative_file_paths"]]
    for f in info.get("files") or []:
        f["path"] = mapping.get(f["path"], f["path"])
    tmp = meta_path.with_name(".metadata.yaml.tmp")
    tmp.write_text(yaml.safe_dump(meta, default_flow_style=False, sort_keys=False), encoding="utf-8")
    os.replace(tmp, meta_path)


def _move_staged_complete(root: Path, dry_run: bool) -> int:
    """Complete bags left in a staging folder (killed between repair and move): move them."""
    failed = 0
    for staging in sorted(p for p in root.rglob(STAGING) if p.is_dir()):
        for bag in sorted(staging.iterdir()):
            if not (bag / "metadata.yaml").is_file():
                continue
            dest = _final_place(bag)
            if dry_run:
                print(f"  complete but staged: {bag} (would move to {dest})")
                continue
            try:
                os.replace(bag, dest)
                _rename_data_files(dest, bag.name, dest.name)
                print(f"  moved complete staged bag {bag} -> {dest}")
            except OSError as err:
                print(f"gmmkvs recover: cannot move {bag} to {dest}: {err}", file=sys.stderr)
                failed += 1
    return failed


def run(args: argparse.Namespace) -> int:
    from gmmkvs_ros.core.bag import BagError, find_partial_bags, recover_bag

    failed = 0
    for root in args.dirs:
        if not root.exists():
            print(f"gmmkvs recover: {root}: no such directory", file=sys.stderr)
            return 2
        if not root.is_dir():
            print(f"gmmkvs recover: {root} is a file, not a directory; pass the folder that "
                  "holds the bags (e.g. the recorder's demo_dir)", file=sys.stderr)
            return 2
        failed += _move_staged_complete(root, args.dry_run)
        partials = find_partial_bags(root)
        if not partials:
            print(f"{root}: no partial bags (nothing to recover)")
            continue
        print(f"{root}: {len(partials)} partial bag(s)", flush=True)
        for bag in partials:
            if args.dry_run:
                print(f"  partial: {bag}")
                continue
            try:
                report = recover_bag(bag, keep_original=not args.no_backup)
            except (BagError, OSError) as err:
                print(f"gmmkvs recover: {bag}: {err}", file=sys.stderr)
                failed += 1
                continue
            dest = bag
            if report.ok:
                dest = _final_place(bag)
                if dest != bag:
                    try:
                        os.replace(bag, dest)
                        _rename_data_files(dest, bag.name, dest.name)
                    except OSError as err:
                        print(f"gmmkvs recover: {bag} was repaired but could not be moved to "
                              f"{dest}: {err}", file=sys.stderr)
                        failed += 1
                        continue
            if args.json:
                d = report.to_dict()
                d["final"] = str(dest)
                print(json.dumps(d))
            elif report.ok:
                dur = report.to_dict()["duration_s"] or 0.0
                print(f"  recovered {bag.name}: {report.messages} messages, {dur:.2f} s "
                      f"-> {dest}")
                for note in report.notes:
                    print(f"    {note}")
            if not report.ok:
                failed += 1
                print(f"gmmkvs recover: {bag}: not recoverable: {'; '.join(report.notes)}",
                      file=sys.stderr)
    return 1 if failed else 0
