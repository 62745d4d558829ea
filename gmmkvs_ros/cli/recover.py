"""``gmmkvs recover DIR``: rebuild every partial bag under DIR (a writer was killed).

A partial bag is a directory holding its MCAP data file but no ``metadata.yaml``.  The
recorder stages bags as ``DEMO_DIR/.partial/NAME`` and moves them to ``DEMO_DIR/NAME``
when they are complete; a recovered staged bag is moved there too (``NAME_recovered``
if that name is taken).  Complete bags are never touched.  The work is done by
:func:`gmmkvs_ros.data.demo_store.recover_partials`, which the recorder runs at start-up.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gmmkvs_ros.data.demo_store import RecoveredBag

NAME = "recover"
HELP = ("Rebuild partial bags left by a killed recorder (truncated MCAP, no metadata.yaml): "
        "every partial bag at or under DIR.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dirs", nargs="+", type=Path, metavar="DIR",
                        help="a bag directory or a folder searched recursively for partial bags")
    parser.add_argument("--no-backup", action="store_true",
                        help="do not keep the cut data file as NAME_0.mcap.truncated")
    parser.add_argument("--dry-run", action="store_true", help="list the partial bags, change nothing")
    parser.add_argument("--json", action="store_true", help="print one JSON report per bag")


def run(args: argparse.Namespace) -> int:
    from gmmkvs_ros.data.demo_store import recover_partials

    failed = 0
    for root in args.dirs:
        if not root.exists():
            print(f"gmmkvs recover: {root}: no such directory", file=sys.stderr)
            return 2
        if not root.is_dir():
            print(f"gmmkvs recover: {root} is a file, not a directory; pass the folder that "
                  "holds the bags (e.g. the recorder's demo_dir)", file=sys.stderr)
            return 2
        results = recover_partials(root, keep_original=not args.no_backup, dry_run=args.dry_run)
        if not results:
            print(f"{root}: no partial bags (nothing to recover)")
            continue
        print(f"{root}: {len(results)} partial bag(s)", flush=True)
        for item in results:
            failed += _show(item, args)
    return 1 if failed else 0


def _show(item: RecoveredBag, args: argparse.Namespace) -> int:
    """Print what was done with one bag; 1 if it failed."""
    bag, final, report = Path(item.partial), item.final, item.report
    if args.dry_run:
        if item.action == "would move":
            print(f"  complete but staged: {bag} (would move to {final})")
        else:
            print(f"  partial: {bag}" + (f" (would go to {final})" if final != str(bag) else ""))
        return 0
    if item.error:  # an I/O step failed (rebuilding, renaming or moving)
        print(f"gmmkvs recover: {item.error}", file=sys.stderr)
        return 1
    if report is None:  # not a bag recover_bag can read at all
        print(f"gmmkvs recover: {bag}: {'; '.join(item.notes)}", file=sys.stderr)
        return 1
    if args.json:
        d = report.to_dict()
        d["final"] = final or str(bag)
        print(json.dumps(d))
    elif item.ok and report.action == "none":
        print(f"  moved complete staged bag {bag} -> {final}")
    elif item.ok:
        dur = report.to_dict()["duration_s"] or 0.0
        print(f"  recovered {bag.name}: {item.messages} messages, {dur:.2f} s -> {final}")
        for note in item.notes:
            print(f"    {note}")
    if not item.ok:
        print(f"gmmkvs recover: {bag}: not recoverable: {'; '.join(item.notes)}", file=sys.stderr)
        return 1
    return 0
