"""The tests' layer over the graph harness :mod:`gmmkvs_ros.ros.graph`.

Only what the tests default differently lives here: node processes load the repository's
``config/gmmkvs.yaml`` unless told otherwise (``params_file=False``: none), and the client
node is called a probe. Everything else is the library's (imported from it, so a test and
``make demo`` drive the graph the same way).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from gmmkvs_ros.ros.graph import (  # noqa: F401  (the tests' API)
    DEFAULT_TIMEOUT,
    Collector,
    GraphNode,
    NodeGroup,
    allocate_domain_id,
    fastdds_shm_clean,
    latched_qos,
    release_domain_id,
    ros_arg_value,
    ros_env,
    run_command,
    wait_until,
)
from gmmkvs_ros.ros import graph as _graph

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config" / "gmmkvs.yaml"
VENV_BIN = Path(sys.executable).parent

#: A test's client node (same class as the demo's and the benches').
Probe = GraphNode


class NodeProcess(_graph.NodeProcess):
    """:class:`gmmkvs_ros.ros.graph.NodeProcess` with ``config/gmmkvs.yaml`` by default."""

    def __init__(self, module: str, domain_id: int, *,
                 params_file: str | os.PathLike | bool | None = None, **kwargs: Any) -> None:
        if params_file is None or params_file is True:
            params_file = CONFIG
        super().__init__(module, domain_id, params_file=params_file or None, **kwargs)


def node_group(domain_id: int, log_dir: str | os.PathLike, **kwargs: Any) -> NodeGroup:
    """A :class:`NodeGroup` whose nodes load ``config/gmmkvs.yaml`` (then their overrides)."""
    kwargs.setdefault("params_file", CONFIG)
    return NodeGroup(domain_id, log_dir=log_dir, **kwargs)


def generator_state_age(diagnostics: list[Any], node: str = "/generator") -> float | None:
    """The newest ``joint_state_age`` (s) the generator reported on /diagnostics, or None."""
    for msg in reversed(diagnostics):
        for status in msg.status:
            if status.name.endswith(node):
                values = {kv.key: kv.value for kv in status.values}
                age = values.get("joint_state_age", "none")
                return None if age == "none" else float(age)
    return None


def wait_generator_has_states(diagnostics: Collector, node: str = "/generator",
                              max_age: float = 0.3, timeout: float = 20.0) -> float:
    """Wait until the generator's own /diagnostics report a joint state younger than max_age.

    A probe receiving sim_arm's /joint_states does not mean the generator does yet: its
    subscription is matched by discovery on its own schedule, and a ``~/generate`` or
    ``~/stop`` before that is rightly answered "no joint states". ``diagnostics`` is a
    probe's Collector on /diagnostics (published every ``diagnostics_period``, 1 s).
    """
    def fresh(msgs):
        age = generator_state_age(msgs, node)
        return age is not None and age <= max_age

    diagnostics.wait_for(fresh, timeout=timeout, what=f"{node} reporting fresh joint states")
    return generator_state_age(diagnostics.messages, node)
