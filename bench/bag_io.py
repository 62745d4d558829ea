"""Bag I/O: writer cost per message, reading a demonstration, crash loss, recovery time.

Figures:

* ``bag_write_per_message``: ``Rosbag2McapWriter.write_raw`` of pre-serialized 200 Hz
  ``sensor_msgs/JointState`` (10 s = 2000 messages, fsync on, the recorder's setting),
  µs per message including close. Competitor: rosbags' own rosbag2 MCAP writer on the
  same bytes (1 MiB chunks, no fsync). Target <= 100 µs (a 1 kHz stream then costs
  <= 10 % of a core).
* ``read_demonstration_sample``: ``read_demonstration`` of msg_samples/demos/demo_07
  (1895 messages; CRC scan + rosbags decode + checks), ms. Competitor: a bare rosbags
  ``AnyReader`` loop deserializing the same messages.
* ``sigkill_loss``: a child process writes /joint_states at 50, 200 and 1000 Hz of log
  time and SIGKILLs itself; ``recover_bag`` then counts what survived. Figure: the
  largest loss in seconds of data; target <= 1 s (issue 7 item 2), the policy bound is
  0.5 s.
* ``recover_60s_bag``: ``recover_bag`` of a 60 s, 200 Hz bag cut in the middle, ms.

Run: ``.venv/bin/python bench/bag_io.py [--repeats N] [--quick]``
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from _common import REPO_ROOT, Target, base_parser, emit, log, make_result, paired  # noqa: E402

JS = "sensor_msgs/msg/JointState"
NAMES = ["shoulder_joint", "upperArm_joint", "foreArm_joint", "wrist1_joint", "wrist2_joint",
         "wrist3_joint"]
T0 = 1_700_000_000_000_000_000


def _messages(n: int, period_ns: int) -> list[tuple[int, bytes]]:
    from gmmkvs_ros.data.bag_metadata import jazzy_typestore

    ts = jazzy_typestore()
    t = ts.types
    out = []
    for i in range(n):
        s = T0 + i * period_ns
        msg = t[JS](header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=s // 10**9, nanosec=s % 10**9), frame_id=""),
            name=NAMES, position=np.full(6, 1e-3 * i), velocity=np.zeros(6), effort=np.zeros(0))
        out.append((s, bytes(ts.serialize_cdr(msg, JS))))
    return out


def bench_write(repeats: int, tmp: Path) -> dict:
    from rosbags.rosbag2 import StoragePlugin, Writer

    from gmmkvs_ros.data.bag_metadata import jazzy_typestore
    from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter

    msgs = _messages(2000, 5_000_000)
    ts = jazzy_typestore()
    k = [0]

    def ours():
        k[0] += 1
        with Rosbag2McapWriter(tmp / f"ours_{k[0]}", fsync=True) as w:
            w.add_topic("/joint_states", JS)
            for s, b in msgs:
                w.write_raw("/joint_states", b, s)

    def theirs():
        k[0] += 1
        with Writer(tmp / f"theirs_{k[0]}", version=9, storage_plugin=StoragePlugin.MCAP) as w:
            c = w.add_connection("/joint_states", JS, typestore=ts)
            for s, b in msgs:
                w.write(c, s, b)

    a, b = paired(ours, theirs, repeats=repeats)
    return make_result(
        "bag_write_per_message", "us/message", a / len(msgs), scale=1e6,
        description="Rosbag2McapWriter.write_raw + close, 2000 JointState at 200 Hz, "
                    "0.5 s / 32 KiB chunks, fsync per chunk",
        competitor="rosbags rosbag2 Writer (MCAP, 1 MiB chunks, no fsync)",
        competitor_samples=b / len(msgs),
        targets=[Target("value", "<=", 100.0, "1 kHz at <= 10 % of a core")])


def bench_read(repeats: int) -> dict:
    from rosbags.highlevel import AnyReader

    from gmmkvs_ros.data.demos import read_demonstration

    bag = Path(REPO_ROOT) / "msg_samples" / "demos" / "demo_07"

    def ours():
        read_demonstration(bag)

    def theirs():
        with AnyReader([bag]) as r:
            for c, _t, raw in r.messages():
                r.deserialize(raw, c.msgtype)

    a, b = paired(ours, theirs, repeats=repeats)
    return make_result(
        "read_demonstration_sample", "ms", a, scale=1e3,
        description="read_demonstration(msg_samples/demos/demo_07): 1895 messages, CRC "
                    "scan, decode, joint matching, stamp checks",
        competitor="bare rosbags AnyReader loop with deserialize", competitor_samples=b)


_CHILD = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from gmmkvs_ros.data.bag_metadata import jazzy_typestore
    from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter
    ts = jazzy_typestore(); t = ts.types
    period = {period}
    w = Rosbag2McapWriter({bag!r}, fsync=True)
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    for i in range({n}):
        s = {t0} + i * period
        m = t["sensor_msgs/msg/JointState"](header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=s // 10**9, nanosec=s % 10**9), frame_id=""),
            name=["a", "b", "c", "d", "e", "f"], position=np.zeros(6), velocity=np.zeros(6),
            effort=np.zeros(0))
        w.write_raw("/joint_states", ts.serialize_cdr(m, "sensor_msgs/msg/JointState"), s)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def bench_sigkill(tmp: Path, quick: bool) -> dict:
    from gmmkvs_ros.data.bag_recovery import recover_bag

    losses, detail = [], {}
    seconds = 3.0 if quick else 6.0
    for rate in (50, 200, 1000):
        period = int(1e9 / rate)
        # stop at a point that is not a chunk boundary
        n = int(seconds * rate) + rate // 3
        bag = tmp / f"kill_{rate}"
        code = _CHILD.format(period=period, bag=str(bag), n=n, t0=T0)
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=300)
        if proc.returncode != -signal.SIGKILL:
            raise RuntimeError(proc.stderr.decode()[-2000:])
        rep = recover_bag(bag, keep_original=False, fsync=False)
        lost_s = (n - rep.messages) / rate
        losses.append(lost_s)
        detail[f"{rate}_hz"] = {"written": n, "recovered": rep.messages, "lost_s": lost_s}
    return make_result(
        "sigkill_loss", "s", [max(losses)],
        description="largest data loss (seconds of stream) after SIGKILL of a writing "
                    "process, over 50/200/1000 Hz; one kill per rate, so no spread",
        targets=[Target("value", "<=", 1.0, "issue 7 item 2"),
                 Target("value", "<=", 0.5, "flush policy bound")],
        extra=detail)


def bench_recover(repeats: int, tmp: Path) -> dict:
    from gmmkvs_ros.data.bag_recovery import recover_bag
    from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter

    msgs = _messages(12000, 5_000_000)
    src = tmp / "src60"
    with Rosbag2McapWriter(src, fsync=False) as w:
        w.add_topic("/joint_states", JS)
        for s, b in msgs:
            w.write_raw("/joint_states", b, s)
    data = (src / "src60_0.mcap").read_bytes()
    times = []
    for r in range(repeats):
        bag = tmp / f"cut60_{r}"
        bag.mkdir()
        (bag / f"cut60_{r}_0.mcap").write_bytes(data[: len(data) // 2])
        t0 = time.perf_counter()
        rep = recover_bag(bag, keep_original=False, fsync=True)
        times.append(time.perf_counter() - t0)
        assert rep.ok
    return make_result("recover_60s_bag", "ms", times, scale=1e3,
                       description="recover_bag of a 60 s 200 Hz JointState bag cut in the "
                                   "middle (about 6000 messages kept), fsync on",
                       extra={"messages_recovered": rep.messages})


def main(argv: list[str] | None = None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="bench-bag-io-"))
    try:
        results = []
        log("bag_io: write")
        results.append(bench_write(args.repeats, tmp))
        log("bag_io: read")
        results.append(bench_read(args.repeats))
        log("bag_io: sigkill")
        results.append(bench_sigkill(tmp, args.quick))
        log("bag_io: recover")
        results.append(bench_recover(args.repeats, tmp))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    emit("bag_io", results, t0, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
