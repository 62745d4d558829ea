"""``gmmkvs inspect PATH``: summary of a bag (or folder of bags) or of a model file."""
from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from gmmkvs_ros.cli._common import fail
from gmmkvs_ros.errors import GmmkvsError

NAME = "inspect"
HELP = "Summarize a bag, a folder of bags or a model file (topics, joint-state demonstration, k, ...)."

_BAG_SUFFIXES = (".mcap", ".db3", ".bag")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                        help="bag directory, .mcap/.db3/.bag file, folder of bags, or model file")
    parser.add_argument("--topic", default="/joint_states", help="JointState topic (default /joint_states)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")


def _bag_info(path: Path, topic: str) -> dict[str, Any]:
    """Topics and counts of a bag (rosbags), plus the demonstration on ``topic``."""
    from gmmkvs_ros.data.bag_metadata import is_partial_bag
    from gmmkvs_ros.data.demos import read_demonstration
    from gmmkvs_ros.data.demonstration import DemoError, DemoWarning

    info: dict[str, Any] = {"path": str(path), "kind": "bag"}
    partial = is_partial_bag(path)
    if not partial:
        try:
            from rosbags.highlevel import AnyReader

            with AnyReader([path]) as r:
                counts: dict[str, int] = {}
                types: dict[str, str] = {}
                for c in r.connections:
                    counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
                    types[c.topic] = c.msgtype
                info.update(
                    start_ns=int(r.start_time) if r.message_count else None,
                    duration_s=(r.end_time - r.start_time) / 1e9 if r.message_count else 0.0,
                    messages=int(r.message_count),
                    topics=[{"name": t, "type": types[t], "count": counts[t]} for t in sorted(counts)],
                )
        except Exception as err:  # corrupt: the demonstration reader says what is left
            info["reader_error"] = f"{type(err).__name__}: {err}"
    else:
        info["partial"] = True
        info["hint"] = f"no metadata.yaml: the writer was killed; run `gmmkvs recover {path}`"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DemoWarning)
        try:
            demo = read_demonstration(path, topic=topic)
            info["demonstration"] = demo.summary()
        except DemoError as err:
            info["demonstration_error"] = str(err)
    notes = [str(w.message) for w in caught if issubclass(w.category, DemoWarning)]
    if notes:
        info["warnings"] = notes
    return info


def _model_info(path: Path) -> dict[str, Any]:
    from gmmkvs_ros.learning.model import TrajectoryModel

    model = TrajectoryModel.load(path)  # ModelFileError names the path
    sel = model.selection_
    info: dict[str, Any] = {
        "path": str(path),
        "kind": "model",
        "mode": model.mode,
        "n_features_in": int(model.n_features_in_),
        "k": int(model.n_components_),
        "k_method": (model.n_components if isinstance(model.n_components, str) else "fixed"),
        "theta": None if sel is None else sel.theta,
        "weights": [round(float(w), 6) for w in model.weights_],
        "target": [float(x) for x in model.target_],
        "stabilized": model.stabilizer_ is not None,
        "demonstrations": getattr(model, "n_demonstrations_", None),
        "samples": getattr(model, "n_samples_", None),
        "duration_s": getattr(model, "duration_", None),
        "params": model.get_params(),
    }
    if sel is not None:
        curve = sel.log_scores if sel.log_scores is not None else sel.scores
        info["curve"] = {"ks": [int(k) for k in sel.ks], "scores": [float(s) for s in curve],
                         "score": "log S_MP" if sel.method == "kvs" else
                         ("total SSE" if sel.method == "elbow" else "BIC")}
    skill = model.metadata_.get("skill") if isinstance(model.metadata_, dict) else None
    if isinstance(skill, dict):
        info["skill"] = {k: skill.get(k) for k in ("space", "joint_names", "tool_offset",
                                                  "target_joints", "urdf")}
    else:
        info["skill"] = None
    return info


def inspect_path(path: Path, topic: str) -> list[dict[str, Any]]:
    """Info dicts for ``path``; ValueError (DemoError, ModelFileError) when unusable."""
    from gmmkvs_ros.data.demos import find_bags
    from gmmkvs_ros.data.demonstration import DemoError
    from gmmkvs_ros.learning.errors import ModelFileError

    if not path.exists():
        raise DemoError(f"{path}: no such file or directory")
    if path.is_dir() or path.suffix.lower() in _BAG_SUFFIXES:
        infos = [_bag_info(b, topic) for b in find_bags(path)]
        for i in infos:
            if "demonstration" not in i and "topics" not in i:
                raise DemoError(i.get("demonstration_error") or f"{i['path']}: unreadable bag")
        return infos
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":  # model files are .npz (zip) archives
        raise ModelFileError(
            f"{path}: neither a bag (.mcap, .db3, .bag, rosbag2 folder) nor a model file "
            "(not an .npz archive)")
    try:
        return [_model_info(path)]
    except ModelFileError as err:
        raise ModelFileError(
            f"{path}: neither a bag (.mcap, .db3, .bag, rosbag2 folder) nor a model file "
            f"({err})") from None


def _print(info: dict[str, Any]) -> None:
    if info["kind"] == "model":
        print(f"{info['path']}: model, {info['mode']} mode, d = {info['n_features_in']}, "
              f"k = {info['k']} ({info['k_method']})")
        sk = info.get("skill")
        if sk:
            print(f"  skill: {sk['space']} space, tool offset {sk['tool_offset']}, joints "
                  f"{', '.join(sk['joint_names'])}")
            print(f"  URDF sha256 {sk['urdf']['sha256'][:16]}... ({sk['urdf']['source']})")
        print(f"  trained on {info['demonstrations']} demonstrations, {info['samples']} points, "
              f"mean duration {info['duration_s']:.2f} s" if info["duration_s"] is not None else "")
        print(f"  target {np.round(info['target'], 4).tolist()}")
        print(f"  weights {info['weights']}")
        if "curve" in info:
            c = info["curve"]
            print(f"  {c['score']} by k: " + ", ".join(f"{k}:{s:.4g}" for k, s in zip(c["ks"], c["scores"])))
        return
    print(f"{info['path']}: bag" + (" (PARTIAL)" if info.get("partial") else ""))
    if "topics" in info:
        print(f"  {info['messages']} messages, {info['duration_s']:.3f} s")
        for t in info["topics"]:
            print(f"  {t['name']}  {t['type']}  {t['count']} messages")
    if info.get("hint"):
        print(f"  {info['hint']}")
    d = info.get("demonstration")
    if d:
        s = d["stats"]
        print(f"  demonstration: {d['samples']} joint states, {d['duration_s']:.3f} s, "
              f"{d['rate_hz']} Hz, time from {s['time_source']} stamps; duplicates "
              f"{s['duplicates']}, out of order {s['out_of_order']}, skipped "
              f"{s['skipped_missing_joints'] + s['skipped_malformed']}")
        print(f"  start {d['start']}")
        print(f"  end   {d['end']}")
    elif info.get("demonstration_error"):
        print(f"  no demonstration: {info['demonstration_error']}")
    for w in info.get("warnings", []):
        print(f"  warning: {w}")


def run(args: argparse.Namespace) -> int:
    out: list[dict[str, Any]] = []
    for p in args.paths:
        try:
            out.extend(inspect_path(p, args.topic))
        except (GmmkvsError, ValueError) as err:  # ModelFileError / BagError are OSErrors
            return fail(NAME, str(err))
    if args.json:
        print(json.dumps(out, indent=1, default=str))
    else:
        for info in out:
            _print(info)
    return 0
