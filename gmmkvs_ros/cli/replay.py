"""``gmmkvs replay BAG...``: publish the recorded /joint_states of bags into the live graph.

``ros2 bag play`` is not available from the package registries these machines reach;
this command plays the JointState topic of rosbag2 (MCAP or sqlite3) and ROS 1 bags at
the recorded rate, so the recorder and the learner can be fed from old recordings.

* The recorded CDR bytes are published as they are (``publish(bytes)``), unless
  ``--restamp`` rewrites ``header.stamp`` to the time of publication (for consumers
  that reject old stamps). ROS 1 bags are converted to CDR.
* It waits (bounded by ``--wait``) for a subscriber, paces messages by their recorded
  log times (scaled by ``--rate``), waits until reliable subscribers acknowledged
  everything, and exits 0. Exit 1: a bag cannot be read; 3: nobody subscribed.

The process starts rclpy: run it with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a
``ROS_DOMAIN_ID`` where DDS must stay on this machine (the Makefile and tests do).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from gmmkvs_ros.cli._common import positive_float
from gmmkvs_ros.errors import CliError

NAME = "replay"
HELP = ("Publish the recorded /joint_states of bags into the live ROS 2 graph at the "
        "recorded rate (instead of ros2 bag play).")

JOINT_STATE = "sensor_msgs/msg/JointState"
EXIT_BAG = 1
EXIT_NO_SUBSCRIBER = 3
EXIT_INTERRUPTED = 130


class ReplayError(CliError, ValueError):
    """A bag cannot be replayed; the message names the bag and what to do."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``gmmkvs replay``."""
    parser.add_argument("bags", nargs="+", type=Path, metavar="BAG",
                        help="bag directories or files, or folders holding bags (played in order)")
    parser.add_argument("--topic", default="/joint_states", help="topic read from the bags")
    parser.add_argument("--publish-topic", default=None,
                        help="topic published to (default: the same as --topic)")
    parser.add_argument("--rate", type=positive_float("--rate"), default=1.0,
                        help="playback speed factor (1 = recorded rate)")
    parser.add_argument("--wait", type=positive_float("--wait", allow_zero=True), default=10.0,
                        help="seconds to wait for a subscriber before giving up (exit 3)")
    parser.add_argument("--subscribers", type=int, default=1,
                        help="number of subscribers to wait for")
    parser.add_argument("--gap", type=positive_float("--gap", allow_zero=True), default=0.5,
                        help="seconds of silence between two bags")
    parser.add_argument("--restamp", action="store_true",
                        help="set header.stamp to the publication time (decode + re-encode)")
    parser.add_argument("--ack-timeout", type=positive_float("--ack-timeout", allow_zero=True), default=10.0,
                        help="seconds to wait at the end for reliable subscribers to acknowledge "
                             "(0 = do not wait: the last messages may then be lost on exit)")
    parser.add_argument("--no-loopback-profile", action="store_true",
                        help="do not apply config/fastdds_localhost.xml (see below)")
    parser.add_argument("--quiet", action="store_true", help="print only errors")
    parser.epilog = (
        "With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, Fast DDS and no "
        "FASTRTPS_DEFAULT_PROFILES_FILE set, this process uses the package's "
        "config/fastdds_localhost.xml (127.0.0.1 + shared memory, 0.1 s heartbeat), so the "
        "final acknowledgement wait takes ~0.1 s instead of up to 3 s.")


@dataclass
class _Bag:
    path: Path
    messages: list[tuple[int, bytes]]  # (log time ns, CDR bytes)


def _expand(paths: list[Path]) -> list[Path]:
    from gmmkvs_ros.data.demos import find_bags
    from gmmkvs_ros.data.demonstration import DemoError

    out: list[Path] = []
    for p in paths:
        try:
            bags = find_bags(p)
        except DemoError as err:
            raise ReplayError(str(err)) from None
        # bags being written (or left by a crash) live under .partial: not complete data
        complete = [b for b in bags if ".partial" not in b.relative_to(p).parts] if p.is_dir() else bags
        if not complete:
            raise ReplayError(f"{p}: only partial bags found; run `gmmkvs recover {p}` first")
        out += complete
    return out


def _read(path: Path, topic: str) -> _Bag:
    """All messages of ``topic`` (JointState) as CDR bytes with their log times."""
    from rosbags.highlevel import AnyReader

    from gmmkvs_ros.data.bag_metadata import jazzy_typestore

    if path.is_dir() and not (path / "metadata.yaml").exists():
        raise ReplayError(f"{path}: no metadata.yaml (a partial bag left by a crash); "
                          f"run `gmmkvs recover {path}` first")
    ts = jazzy_typestore()
    try:
        with AnyReader([path], default_typestore=ts) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                topics = sorted({c.topic for c in reader.connections})
                raise ReplayError(f"{path}: no topic {topic!r} (topics: {topics or 'none'}); "
                                  "pass the joint states topic with --topic")
            types = sorted({c.msgtype for c in conns})
            if types != [JOINT_STATE]:
                raise ReplayError(f"{path}: {topic!r} carries {', '.join(types)}, not {JOINT_STATE}")
            msgs = []
            for conn, log_ns, raw in reader.messages(connections=conns):
                data = bytes(raw) if reader.is2 else bytes(ts.ros1_to_cdr(raw, conn.msgtype))
                msgs.append((int(log_ns), data))
    except ReplayError:
        raise
    except Exception as err:  # rosbags raises several unrelated types for broken files
        raise ReplayError(f"{path}: cannot be read ({type(err).__name__}: {err}); "
                          "check the file or run `gmmkvs recover` on its folder") from err
    if not msgs:
        raise ReplayError(f"{path}: topic {topic!r} has no messages")
    msgs.sort(key=lambda m: m[0])
    return _Bag(path, msgs)


def _schedule(bags: list[_Bag], rate: float, gap: float) -> Iterator[tuple[float, bytes, int]]:
    """(seconds after start, data, bag index) for every message of every bag."""
    offset = 0.0
    for i, bag in enumerate(bags):
        first = bag.messages[0][0]
        last = 0.0
        for log_ns, data in bag.messages:
            last = (log_ns - first) * 1e-9 / rate
            yield offset + last, data, i
        offset += last + gap


def _loopback_profile(args: argparse.Namespace) -> str | None:
    """Apply config/fastdds_localhost.xml to this process when that changes nothing else.

    Only on a loopback-only graph, with Fast DDS and no profile chosen by the user: the
    profile binds to 127.0.0.1 (+ SHM) and shortens the heartbeat, so reliable
    subscribers acknowledge the last messages in ~0.1 s rather than up to 3 s.
    """
    if args.no_loopback_profile or os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
        return None
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        return None
    if os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return None
    from gmmkvs_ros.data.paths import config_path

    try:
        xml = config_path("fastdds_localhost.xml")
    except FileNotFoundError:
        return None
    if not xml.is_file():
        return None  # Fast DDS would only log a missing file and use its defaults
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(xml)
    return str(xml)


def run(args: argparse.Namespace) -> int:
    """Replay the bags; returns the exit status."""
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    if args.subscribers < 0:
        print("gmmkvs replay: --subscribers must be >= 0", file=sys.stderr)
        return 2
    try:
        paths = _expand(list(args.bags))
        bags = [_read(p, args.topic) for p in paths]
    except ReplayError as err:
        print(f"gmmkvs replay: {err}", file=sys.stderr)
        return EXIT_BAG
    total = sum(len(b.messages) for b in bags)
    say(f"replaying {total} messages from {len(bags)} bag(s) at rate x{args.rate:g}")

    profile = _loopback_profile(args)
    if profile:
        say(f"using the Fast DDS loopback profile {profile}")
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    rclpy.init(args=[])
    node = rclpy.create_node("gmmkvs_replay")
    topic = args.publish_topic or args.topic
    qos = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(JointState, topic, qos)
    sent = 0
    try:
        deadline = time.monotonic() + args.wait
        while pub.get_subscription_count() < args.subscribers:
            if time.monotonic() > deadline:
                print(f"gmmkvs replay: no subscriber on {topic} after {args.wait:g} s "
                      f"({pub.get_subscription_count()} of {args.subscribers}); start the "
                      "recorder (same ROS_DOMAIN_ID) or raise --wait", file=sys.stderr)
                return EXIT_NO_SUBSCRIBER
            time.sleep(0.01)
        start = time.monotonic()
        current = -1
        for t, data, i in _schedule(bags, args.rate, args.gap):
            if i != current:
                current = i
                say(f"  {bags[i].path} ({len(bags[i].messages)} messages)")
            delay = start + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing at the recorded rate
            if args.restamp:
                msg = deserialize_message(data, JointState)
                msg.header.stamp = node.get_clock().now().to_msg()
                data = serialize_message(msg)
            pub.publish(data)
            sent += 1
        # Fast DDS acknowledges on its heartbeat (every 3 s by default): this can take a while
        acked = args.ack_timeout == 0 or pub.wait_for_all_acked(Duration(seconds=args.ack_timeout))
        if not acked:
            print(f"gmmkvs replay: not every subscriber acknowledged within "
                  f"{args.ack_timeout:g} s; the last messages may be lost", file=sys.stderr)
        say(f"replayed {sent} messages in {time.monotonic() - start:.2f} s")
        return 0
    except KeyboardInterrupt:
        print(f"gmmkvs replay: interrupted after {sent} of {total} messages", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception:
        if rclpy.ok():
            raise
        print(f"gmmkvs replay: stopped by a signal after {sent} of {total} messages", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    """``python -m gmmkvs_ros.cli.replay``: the subcommand without loading the whole CLI."""
    parser = argparse.ArgumentParser(prog="gmmkvs replay", description=HELP)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
