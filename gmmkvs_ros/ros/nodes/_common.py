"""Shared plumbing of the gmmkvs_ros nodes: diagnostics and ``main()``.

The parameter table (:class:`~gmmkvs_ros.ros.params.ParamSpec`,
:class:`~gmmkvs_ros.ros.params.ParameterBinding`, :func:`~gmmkvs_ros.ros.params.settings_from`)
is :mod:`gmmkvs_ros.ros.params`.

:func:`run_node` is the body of every node's ``main()``: a bad parameter prints its
message and exits 2, SIGINT/SIGTERM end the process with exit status 0.
"""
from __future__ import annotations

import sys
import time
import traceback
from typing import Any, Callable, Mapping, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node

from gmmkvs_ros.ros.params import ParameterError

__all__ = [
    "DiagnosticsPublisher",
    "OK",
    "WARN",
    "ERROR",
    "STALE",
    "run_node",
]

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


class DiagnosticsPublisher:
    """Publish the node's state on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray).

    Parameters
    ----------
    node : rclpy.node.Node
        Owner of the publisher and timer.
    status_fn : callable
        ``status_fn() -> (level, message, values)`` with level one of OK/WARN/ERROR/STALE
        (bytes as in DiagnosticStatus) and values a mapping of key -> value (str()-ed).
    period : float
        Seconds between publications (rosdiagnostics convention: 1 s).
    hardware_id : str
        Identifies what the status describes (e.g. ``aubo_c5_sim``).
    """

    def __init__(
        self,
        node: Node,
        status_fn: Callable[[], tuple[int | bytes, str, Mapping[str, Any]]],
        *,
        period: float = 1.0,
        hardware_id: str = "",
        callback_group=None,
    ) -> None:
        self._node = node
        self._status_fn = status_fn
        self._hardware_id = hardware_id
        self.publisher = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.timer = node.create_timer(period, self.publish, callback_group=callback_group)

    def status(self) -> DiagnosticStatus:
        """The current status as a message (also useful in tests and responses)."""
        level, message, values = self._status_fn()
        if isinstance(level, int):
            level = bytes([level])
        return DiagnosticStatus(
            level=level,
            name=f"gmmkvs_ros: {self._node.get_fully_qualified_name()}",
            message=message,
            hardware_id=self._hardware_id,
            values=[KeyValue(key=str(k), value=_kv_str(v)) for k, v in values.items()],
        )

    def publish(self) -> None:
        """Publish one DiagnosticArray now."""
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = [self.status()]
        self.publisher.publish(msg)


def _kv_str(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def run_node(
    node_factory: Callable[[], Node],
    args: Sequence[str] | None = None,
    *,
    multithreaded: bool = False,
    num_threads: int | None = None,
) -> int:
    """Body of a node's ``main()``: init, spin, clean shutdown; returns the exit status.

    Parameters
    ----------
    node_factory : callable
        Builds the node (usually the Node subclass itself).
    args : sequence of str, optional
        Command line (``--ros-args ...``); None means ``sys.argv``.
    multithreaded : bool
        Spin on a MultiThreadedExecutor (nodes with long callbacks in their own group).
    num_threads : int, optional
        Threads of the MultiThreadedExecutor (default: rclpy's choice).

    Returns
    -------
    int
        0 after SIGINT/SIGTERM or a normal end, 2 when a parameter was rejected at
        start-up (the message is printed to stderr).
    """
    rclpy.init(args=list(args) if args is not None else None)
    node: Node | None = None
    if multithreaded:
        executor = MultiThreadedExecutor(num_threads=num_threads)
    else:
        executor = SingleThreadedExecutor()
    status = 0
    try:
        node = node_factory()
        executor.add_node(node)
        _spin_forever(executor, node)
    except ParameterError as err:
        print(f"error: {err}", file=sys.stderr, flush=True)
        status = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # A callback was publishing while SIGINT/SIGTERM shut the context down
        # ("publisher's context is invalid"): that is the requested shutdown, not a fault.
    finally:
        executor.shutdown(timeout_sec=5.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def _spin_forever(executor: Any, node: Node) -> None:
    """Spin until shutdown; a callback that raises is logged and the node keeps running.

    rclpy re-raises a callback's exception out of ``spin()``, which would end the process
    on one bad message or request (a node keeps running after a failed request).
    """
    while True:
        try:
            executor.spin()
            return
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as err:  # noqa: BLE001 - see the docstring
            if not rclpy.ok():
                raise  # the context went down under a callback: handled by run_node
            node.get_logger().error(
                f"a callback raised {type(err).__name__}: {err}; the node keeps running\n"
                + traceback.format_exc())


def monotonic() -> float:
    """Seconds on a monotonic clock (for rates and timeouts, never for stamps)."""
    return time.monotonic()
