"""recorder: each demonstration on /joint_states becomes one rosbag2 MCAP bag.

* Subscribes ``joint_states_topic`` with ``raw=True``: the CDR bytes as received are
  written to the bag (no decode/re-encode); messages are also deserialized, only to
  check joint names and to measure joint speed.
* Services (std_srvs/Trigger): ``~/start``, ``~/stop`` (save), ``~/discard``.
  ``segmentation: auto`` starts a demonstration when the largest joint speed exceeds
  ``speed_threshold`` (keeping ``pre_roll`` s from before) and ends it after
  ``still_time`` s without motion; motions shorter than ``min_duration`` are dropped.
* A bag is written under ``demo_dir/.partial/NAME`` and moved to ``demo_dir/NAME``
  when complete; crash leftovers are rebuilt at start-up (``recover_on_start``).
  Chunks are written out every ``chunk_size`` bytes or ``flush_period`` s (fsync-ed
  with ``fsync: true``), which bounds what a SIGKILL loses.
* Responses and ``~/status`` (std_msgs/String JSON, transient local) give the bag's
  name, duration, message count and drops (messages missing by the header stamps'
  nominal period) and gaps (stamp intervals over ``gap_factor`` periods); /diagnostics too.
* Every message is judged on its own: larger than ``max_message_bytes`` (refused
  unread), undecodable, without the arm's joints, or with positions not matching its
  names: refused and counted (``rejected``) in the answer, the bag's metadata.yaml
  ``custom_data`` and diagnostics. Non-finite positions and header stamps that jump
  (backwards, or ahead of the receive clock by more than ``stamp_tolerance``) are kept
  (a bag is a record) but counted and flagged; time limits never trust such a stamp.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from gmmkvs_ros.data import demo_store
from gmmkvs_ros.ros.conversions import joint_name_mismatch, trigger_message
from gmmkvs_ros.data.bag_metadata import BagError, default_qos_profile
from gmmkvs_ros.data.recording import (
    REJECT_KINDS,
    Recording,
    StampClock,
    close_recording,
    discard_recording,
    headline,
    open_recording,
)
from gmmkvs_ros.data.segmentation import DISCARD, FINISH, MotionSegmenter, SegmentationSettings
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.ros.params import ParameterBinding, ParamSpec, positive, settings_from
from gmmkvs_ros.ros.nodes._common import ERROR, OK, WARN, DiagnosticsPublisher, run_node

__all__ = ["Recorder", "RecorderSettings", "main"]


def _names_check(v: Sequence[str]) -> str | None:
    if len(set(v)) != len(v) or any(not n for n in v):
        return f"joint_names must be distinct and non-empty; got {list(v)}"
    return None


SPECS = (
    ParamSpec("joint_states_topic", "/joint_states", "Topic recorded (sensor_msgs/JointState).",
              read_only=True),
    ParamSpec("qos_reliability", "reliable", "Reliability of the subscription.",
              choices=("reliable", "best_effort"), read_only=True),
    ParamSpec("qos_depth", 1000, "Subscription queue depth (deep: nothing dropped while writing).",
              min=1, max=100000, read_only=True),
    ParamSpec("joint_names", list(JOINT_NAMES), "Joints of the configured arm.", kind="str_list",
              read_only=True, check=_names_check),
    ParamSpec("demo_dir", "~/gmmkvs_demos", "Directory every bag is written under.",
              read_only=True, check=lambda v: None if v.strip() else "demo_dir is empty; give a directory"),
    ParamSpec("demo_name", "",
              "Name of the next bag relative to demo_dir ('' = <name_prefix>_NNNN); used once.",
              check=demo_store.check_demo_name),
    ParamSpec("name_prefix", "demo", "Prefix of automatic bag names.", check=demo_store.check_prefix),
    ParamSpec("segmentation", "manual", "manual: ~/start and ~/stop; auto: by joint speed.",
              choices=("manual", "auto")),
    ParamSpec("speed_threshold", 0.05, "rad/s; largest joint speed that counts as moving (auto).",
              min=0.0, max=10.0, check=positive("speed_threshold")),
    ParamSpec("still_time", 0.6, "s without motion that ends an auto demonstration.",
              min=0.01, max=60.0),
    ParamSpec("min_duration", 1.0, "s; shorter auto demonstrations (blips) are discarded.",
              min=0.0, max=600.0),
    ParamSpec("pre_roll", 0.2, "s of data kept from before the motion started (auto).",
              min=0.0, max=10.0),
    ParamSpec("max_duration", 600.0, "s; a longer recording is stopped and saved.",
              min=1.0, max=86400.0),
    ParamSpec("gap_factor", 1.5, "A stamp gap above gap_factor x the nominal period counts as a gap.",
              min=1.01, max=100.0),
    ParamSpec("max_message_bytes", 65536,
              "Bytes; a serialized JointState larger than this is refused unread and counted.",
              min=256, max=64 * 1024 * 1024),
    ParamSpec("stamp_tolerance", 1.0,
              "s; a header stamp going backwards, or ahead of the receive clock by more than "
              "this since the last trusted stamp, is a stamp jump (counted, not trusted).",
              min=0.01, max=60.0),
    ParamSpec("chunk_size", 32768, "Bytes per MCAP chunk.", min=1024, max=64 * 1024 * 1024,
              read_only=True),
    ParamSpec("flush_period", 0.5, "s; a chunk is written out at least this often.",
              min=0.01, max=10.0, read_only=True),
    ParamSpec("fsync", True, "fsync each written chunk.", read_only=True),
    ParamSpec("recover_on_start", True, "Rebuild partial bags left by a crash at start-up.",
              read_only=True),
    ParamSpec("status_period", 1.0, "s between /diagnostics and ~/status updates.",
              min=0.05, max=60.0, read_only=True),
)


@settings_from(SPECS)
class RecorderSettings:
    """Validated parameters of :class:`Recorder` (fields and defaults: :data:`SPECS`)."""

    @property
    def segmentation_settings(self) -> SegmentationSettings:
        return SegmentationSettings(self.speed_threshold, self.still_time, self.min_duration,
                                    self.pre_roll)


class Recorder(Node):
    """Record demonstrations from /joint_states into rosbag2 MCAP bags (raw CDR)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("recorder", **kwargs)
        self._params = ParameterBinding(self, SPECS, RecorderSettings, on_change=self._settings_changed)
        s = self._params.settings
        self._demo_dir = Path(s.demo_dir).expanduser().resolve()
        self._names = tuple(s.joint_names)
        self._rec: Recording | None = None
        self._seg = MotionSegmenter()
        # joint-name check cached per name list (the verdict depends on the names only);
        # everything else about a message is checked on every message
        self._names_key: tuple[str, ...] | None = None
        self._names_problem: str | None = None
        self._names_index: list[int] | None = None
        self._last_problem: tuple[str, str] | None = None  # (kind, reason) if the newest was bad
        self._logged_problem: str | None = None
        self._last_good_ns: int | None = None
        self._rejected = dict.fromkeys(REJECT_KINDS, 0)
        self._nonfinite = 0
        self._stamp_jumps = 0
        self._stamps = StampClock(s.stamp_tolerance)
        self._received = 0
        self._saved = 0
        self._discarded = 0
        self._blips = 0
        self._last_result: dict[str, Any] | None = None
        self._error: str | None = None
        self._recovered: list[dict] = []

        if s.recover_on_start:
            self._recover()
        qos = QoSProfile(
            depth=s.qos_depth, history=HistoryPolicy.KEEP_LAST,
            reliability=(ReliabilityPolicy.RELIABLE if s.qos_reliability == "reliable"
                         else ReliabilityPolicy.BEST_EFFORT),
        )
        self._sub = self.create_subscription(JointState, s.joint_states_topic, self._on_msg, qos, raw=True)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        self._status_pub = self.create_publisher(String, "~/status", latched)
        self.create_service(Trigger, "~/start", self._on_start)
        self.create_service(Trigger, "~/stop", self._on_stop)
        self.create_service(Trigger, "~/discard", self._on_discard)
        self._diag = DiagnosticsPublisher(self, self._diag_status, period=s.status_period,
                                          hardware_id="gmmkvs_recorder")
        self.create_timer(s.status_period, self._publish_status)
        self.create_timer(s.flush_period, self._flush)
        self.get_logger().info(
            f"recording {s.joint_states_topic} into {self._demo_dir} "
            f"(segmentation {s.segmentation}, chunks of {s.chunk_size} B or {s.flush_period:g} s)"
        )
        self._publish_status()

    # -- start-up ------------------------------------------------------------------------
    def _recover(self) -> None:
        if not self._demo_dir.is_dir():
            return
        try:
            results = demo_store.recover_partials(self._demo_dir, fsync=self._params.settings.fsync)
        except (OSError, ValueError) as err:
            self._error = f"recovering partial bags under {self._demo_dir} failed: {err}"
            self.get_logger().error(self._error)
            return
        for r in results:
            self._recovered.append(r.to_dict())
            if r.ok:
                self.get_logger().warning(
                    f"recovered partial bag {r.partial} -> {r.final} ({r.messages} messages)")
            else:
                self.get_logger().error(f"could not recover {r.partial}: {'; '.join(r.notes)}")
        io_errors = [r.error for r in results if r.error]
        if io_errors:
            self._error = (f"recovering partial bags under {self._demo_dir} failed: "
                           + "; ".join(io_errors))

    def _settings_changed(self, s: RecorderSettings) -> None:
        self._stamps.tolerance = s.stamp_tolerance  # max_message_bytes is read per message
        self.get_logger().info(f"parameters changed: segmentation {s.segmentation}, "
                               f"speed_threshold {s.speed_threshold:g}, demo_name {s.demo_name!r}")
        self._publish_status()

    # -- messages ------------------------------------------------------------------------
    def _on_msg(self, data: bytes) -> None:
        recv_ns = self.get_clock().now().nanoseconds
        self._received += 1
        s = self._params.settings
        if len(data) > s.max_message_bytes:  # refused unread: decoding it would stall us
            self._reject("oversize", f"a {len(data)}-byte JointState is larger than "
                                     f"max_message_bytes {s.max_message_bytes}")
            return
        try:
            msg = deserialize_message(data, JointState)
        except Exception as err:  # noqa: BLE001 - malformed bytes must not kill the node
            self._reject("undecodable", f"undecodable JointState: {err}")
            return
        names = tuple(msg.name)
        if names != self._names_key:
            self._names_key = names
            self._names_problem = joint_name_mismatch(names, self._names)
            where = {n: i for i, n in enumerate(names)}
            self._names_index = None if self._names_problem else [where[n] for n in self._names]
        if self._names_problem:
            self._reject("mismatched", self._names_problem)
            return  # never mix another arm's (or a broken publisher's) data into a demo
        if len(msg.position) != len(names):
            self._reject("malformed", f"{len(names)} joint names but {len(msg.position)} positions")
            return
        self._last_problem = None
        self._last_good_ns = recv_ns
        q = np.asarray(msg.position, float)[self._names_index]
        nonfinite = not bool(np.all(np.isfinite(q)))
        if nonfinite:
            self._nonfinite += 1
            self.get_logger().warning("/joint_states: non-finite joint position recorded as is "
                                      "(counted; preprocessing repairs or refuses it)",
                                      throttle_duration_sec=5.0)
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        t, jumped = self._stamps(stamp if stamp > 0 else recv_ns * 1e-9, recv_ns * 1e-9)
        if jumped:
            self._stamp_jumps += 1
            self.get_logger().warning(
                f"/joint_states: header stamp {stamp:.6f} s jumped (backwards or more than "
                f"stamp_tolerance {s.stamp_tolerance:g} s ahead of the receive clock); "
                "counted, timed by receive time", throttle_duration_sec=5.0)
        velocity = (np.asarray(msg.velocity, float)[self._names_index]
                    if len(msg.velocity) == len(names) else None)
        speed = self._seg.speed(q, velocity, t)
        if s.segmentation == "auto":
            self._auto((data, recv_ns, stamp, t, nonfinite, jumped), speed, s)
        elif self._rec is not None:
            self._write(data, recv_ns, stamp, t, nonfinite, jumped)
        # the limit follows the receive clock: a stamp, however wrong, cannot end a recording
        if self._rec is not None and self._rec.receive_duration >= s.max_duration:
            self.get_logger().warning(f"{self._rec.name} reached max_duration {s.max_duration:g} s; saving")
            self._finish()

    def _reject(self, kind: str, reason: str) -> None:
        """Count a refused message (totals, and the recording in progress)."""
        self._rejected[kind] += 1
        if self._rec is not None:
            self._rec.rejected[kind] += 1
        self._last_problem = (kind, reason)
        if reason != self._logged_problem:  # each new problem once, repeats throttled
            self._logged_problem = reason
            self.get_logger().error(f"/joint_states message refused ({kind}): {reason}")
        else:
            self.get_logger().error(f"/joint_states messages refused ({kind}): {reason}",
                                    throttle_duration_sec=5.0)

    def _stream_problem(self) -> str | None:
        """Why no good state is arriving: the newest message was bad and none was good lately."""
        if self._last_problem is None:
            return None
        now = self.get_clock().now().nanoseconds
        if self._last_good_ns is not None and now - self._last_good_ns < 500_000_000:
            return None  # good messages are arriving too (e.g. a gripper's own states interleaved)
        return self._last_problem[1]

    def _auto(self, item: tuple[bytes, int, float, float, bool, bool], speed: float,
              s: RecorderSettings) -> None:
        """Auto segmentation (data.segmentation): open, write, save or discard as it answers."""
        t = item[3]
        if self._rec is None:
            pre = self._seg.waiting(item, t, speed, s.segmentation_settings)
            if pre is None:
                return
            if self._begin("auto") is not None:
                self._seg.open_failed()
                return
            for queued in pre:
                self._write(*queued)
                if self._rec is None:
                    break
            return
        self._write(*item)
        if self._rec is None:
            return
        verdict = self._seg.recording(t, speed, s.segmentation_settings,
                                      auto_started=self._rec.how == "auto")
        if verdict == DISCARD:
            self._blips += 1
            self.get_logger().info(f"motion of {self._seg.motion_duration:.3f} s < min_duration "
                                   f"{s.min_duration:g} s: discarded as a blip")
            self._abort()
        elif verdict == FINISH:
            self._finish()

    def _write(self, data: bytes, recv_ns: int, stamp: float, t: float, nonfinite: bool,
               jumped: bool) -> None:
        rec = self._rec
        try:
            rec.add(data, recv_ns, stamp, t, nonfinite=nonfinite, jumped=jumped)
        except (BagError, OSError) as err:
            self._fail(f"writing {rec.staged} failed: {err}")

    def _flush(self) -> None:
        if self._rec is None:
            return
        try:
            self._rec.writer.flush()
        except (BagError, OSError) as err:
            self._fail(f"flushing {self._rec.staged} failed: {err}")

    def _fail(self, reason: str) -> None:
        """A write error (disk full, bag directory removed, file replaced): stop, say what is left."""
        rec = self._rec
        self._rec = None
        self._seg.reset()
        try:
            rec.writer.check_on_disk()
            on_disk = True
        except (BagError, OSError):
            on_disk = False  # deleted or replaced: nothing of this recording can be recovered
        try:
            rec.writer.abort()
        except Exception:  # noqa: BLE001 - already failing; the report below is what matters
            pass
        if on_disk:
            kept = (f"; {rec.name} is NOT saved: what reached the disk stays in {rec.staged} "
                    f"(`gmmkvs recover {self._demo_dir}` restores it)")
        else:
            kept = f"; {rec.name} is NOT saved: none of its {rec.count} messages is on disk"
        self._error = reason + kept
        self.get_logger().error(self._error)
        self._last_result = {**rec.summary(), "saved": False, "error": self._error}
        self._publish_status()

    # -- recordings ----------------------------------------------------------------------
    def _begin(self, how: str) -> str | None:
        """Open a new bag; returns the reason it could not be opened, or None."""
        s = self._params.settings
        name = s.demo_name or demo_store.next_demo_name(self._demo_dir, s.name_prefix)
        try:
            rec = open_recording(self._demo_dir, name, s.joint_states_topic, self._offered_qos(s),
                                 how=how, gap_factor=s.gap_factor, chunk_size=s.chunk_size,
                                 flush_period=s.flush_period, fsync=s.fsync)
        except (ValueError, OSError) as err:  # DemoPathError: ValueError; BagError: OSError
            reason = f"cannot start recording {name!r} under {self._demo_dir}: {err}"
            self._error = reason
            self.get_logger().error(reason)
            return reason
        self._error = None
        self._rec = rec
        if s.demo_name:
            from rclpy.parameter import Parameter

            self.set_parameters([Parameter("demo_name", value="")])  # a name is used once
        self.get_logger().info(f"recording {name} ({how})")
        self._publish_status()
        return None

    def _offered_qos(self, s: RecorderSettings) -> dict[str, Any]:
        infos = self.get_publishers_info_by_topic(s.joint_states_topic)
        if infos:
            q = infos[0].qos_profile
            prof = default_qos_profile(
                "reliable" if q.reliability == ReliabilityPolicy.RELIABLE else "best_effort",
                max(int(q.depth), 1))
            prof["durability"] = ("transient_local" if q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                  else "volatile")
            return prof
        return default_qos_profile(s.qos_reliability, s.qos_depth)

    def _finish(self) -> dict[str, Any] | str:
        """Close and move the current bag into place; returns its summary or a failure reason."""
        rec = self._rec
        self._rec = None
        self._seg.reset()
        try:
            close_recording(rec)
        except (ValueError, OSError) as err:
            if not rec.writer.data_path.is_file():
                left = "; none of its data is on disk"
            elif "gmmkvs recover" in str(err):
                left = ""  # the writer's message already says how to restore it
            else:
                left = f"; the partial bag stays in {rec.staged} (`gmmkvs recover {self._demo_dir}`)"
            self._error = f"saving {rec.name} failed, it is NOT saved: {err}{left}"
            self.get_logger().error(self._error)
            self._last_result = {**rec.summary(), "saved": False, "error": self._error}
            self._publish_status()
            return self._error
        self._saved += 1
        result = {**rec.summary(), "saved": True}
        if self._rejected["mismatched"]:
            result["mismatched_total"] = self._rejected["mismatched"]
        self._last_result = result
        self.get_logger().info(headline("saved", result))
        self._publish_status()
        return result

    def _abort(self) -> dict[str, Any]:
        rec = self._rec
        self._rec = None
        self._seg.reset()
        discard_recording(rec, self._demo_dir)
        self._discarded += 1
        result = {**rec.summary(), "saved": False, "discarded": True}
        self._last_result = result
        self._publish_status()
        return result

    # -- services ------------------------------------------------------------------------
    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        s = self._params.settings
        response.success = False
        if self._rec is not None:
            response.message = trigger_message(
                f"already recording {self._rec.name}: call ~/stop or ~/discard first",
                self._rec.summary())
            return response
        if s.segmentation == "auto":
            response.message = ("segmentation is auto: demonstrations start when the arm moves; "
                                "set segmentation to manual to start by hand")
            return response
        problem = self._stream_problem()
        if problem:
            response.message = (f"not started: no usable /joint_states (the latest was refused: "
                                f"{problem}); fix the publisher or the recorder's joint_names")
            return response
        reason = self._begin("manual")
        if reason:
            response.message = reason
            return response
        response.success = True
        waiting = "" if self._received else " (no /joint_states received yet)"
        response.message = trigger_message(
            f"recording {self._rec.name}{waiting}",
            {"name": self._rec.name, "path": str(self._rec.final)})
        return response

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._rec is None:
            response.success = False
            last = self._last_result or {}
            if last.get("error"):
                response.message = trigger_message(
                    f"not recording: {last['name']} was stopped by an error and is NOT saved: "
                    f"{last['error']}", last)
            else:
                response.message = "not recording: nothing to stop (call ~/start first)"
                if self._error:
                    response.message += f"; last error: {self._error}"
            return response
        result = self._finish()
        if isinstance(result, str):
            response.success = False
            response.message = result
            return response
        response.success = True
        response.message = trigger_message(headline("saved", result), result)
        return response

    def _on_discard(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._rec is None:
            response.success = False
            response.message = "not recording: nothing to discard"
            return response
        result = self._abort()
        response.success = True
        response.message = trigger_message(headline("discarded", result), result)
        return response

    def destroy_node(self) -> None:
        """Save the open recording (as ``ros2 bag record`` does on Ctrl-C), then destroy."""
        rec, self._rec = self._rec, None
        if rec is not None:
            try:
                close_recording(rec)
                self.get_logger().info(headline("saved at shutdown", rec.summary()))
            except (ValueError, OSError) as err:
                self.get_logger().error(
                    f"saving {rec.name} at shutdown failed: {err}; the partial bag stays in "
                    f"{rec.staged} and is recovered at the next start")
        super().destroy_node()

    # -- status --------------------------------------------------------------------------
    def _state(self) -> str:
        if self._rec is not None:
            return "recording"
        return "waiting_for_motion" if self._params.settings.segmentation == "auto" else "idle"

    def status_dict(self) -> dict[str, Any]:
        """Everything ~/status reports."""
        return {
            "state": self._state(),
            "segmentation": self._params.settings.segmentation,
            "demo_dir": str(self._demo_dir),
            "current": self._rec.summary() if self._rec else None,
            "last": self._last_result,
            "saved": self._saved,
            "discarded": self._discarded,
            "blips": self._blips,
            "received": self._received,
            "rejected": sum(self._rejected.values()),
            **self._rejected,
            "nonfinite": self._nonfinite,
            "stamp_jumps": self._stamp_jumps,
            "joint_name_mismatch": (self._last_problem[1] if self._last_problem
                                    and self._last_problem[0] == "mismatched" else None),
            "last_rejected": (None if self._last_problem is None else
                              {"kind": self._last_problem[0], "reason": self._last_problem[1]}),
            "last_good_age": (None if self._last_good_ns is None else round(
                (self.get_clock().now().nanoseconds - self._last_good_ns) * 1e-9, 3)),
            "error": self._error,
            "recovered": self._recovered,
        }

    def _publish_status(self) -> None:
        self._status_pub.publish(String(data=json.dumps(self.status_dict(), default=str)))

    def _diag_status(self):
        st = self.status_dict()
        values = {k: st[k] for k in ("state", "segmentation", "demo_dir", "saved", "discarded",
                                     "blips", "received", "rejected", *REJECT_KINDS,
                                     "nonfinite", "stamp_jumps")}
        cur = st["current"] or {}
        values.update({f"current_{k}": cur.get(k, "") for k in (
            "name", "count", "duration", "drops", "rejected", "nonfinite", "stamp_jumps")})
        if self._error:
            return ERROR, self._error, values
        problem = self._stream_problem()
        if problem:
            return WARN, f"/joint_states refused: {problem}", values
        flagged = [f"{cur[k]} {label}" for k, label in (
            ("drops", "messages missing (stamp gaps)"), ("rejected", "messages refused"),
            ("nonfinite", "non-finite samples"), ("stamp_jumps", "stamp jumps")) if cur.get(k)]
        if flagged:
            return WARN, f"recording {cur['name']}: " + ", ".join(flagged), values
        msg = f"recording {cur['name']}" if cur else st["state"]
        return OK, msg, values


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run gmmkvs_ros recorder``: record until SIGINT/SIGTERM (saving what is open)."""
    return run_node(Recorder, args)


if __name__ == "__main__":
    sys.exit(main())
