"""Start the gmmkvs_ros stack: recorder, learner and generator (and sim_arm with sim:=true).

    ros2 launch gmmkvs_ros gmmkvs.launch.py
    ros2 launch gmmkvs_ros gmmkvs.launch.py sim:=true dry_run:=true
    ros2 launch gmmkvs_ros gmmkvs.launch.py params_file:=/path/my.yaml namespace:=arm1

Arguments
---------
params_file : path, default <share>/gmmkvs_ros/config/gmmkvs.yaml
    Parameters file with one ``<node>: ros__parameters:`` section per node (a ``/**``
    section applies to all of them).
use_sim_time : bool, default false
    Every node takes its clock from /clock.
namespace : str, default ""
    Namespace of the nodes. The sections of params_file apply whatever the namespace (the
    launch file reads the file and hands each node its own section), and the generator
    follows the model announcements of the learner started here.
dry_run : bool, default false
    The generator plans and publishes its preview only; nothing goes to the controller.
sim : bool, default false
    Also start ``sim_arm``, the simulated AUBO-C5 driver and trajectory controller.

Not run in CI (``ros2 launch`` is not installable there); test/test_launch.py checks the
names this file uses against the package.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

PACKAGE = "gmmkvs_ros"
#: Executables (console scripts of setup.py) this file starts, in start order.
NODES = ("recorder", "learner", "generator")
SIM_NODE = "sim_arm"
#: name -> (default, description); the default of params_file is filled in at launch time.
ARGUMENTS = {
    "params_file": ("", "Parameters YAML (default: the installed config/gmmkvs.yaml)"),
    "use_sim_time": ("false", "Use /clock for every node"),
    "namespace": ("", "Namespace of the nodes"),
    "dry_run": ("false", "Generator: plan and preview only, send nothing to the controller"),
    "sim": ("false", "Also start sim_arm (simulated driver + trajectory controller)"),
}


def as_bool(name: str, text: str) -> bool:
    """A launch argument's text as a bool; raises ValueError naming the argument."""
    value = text.strip().lower()
    if value in ("true", "1", "yes", "on"):
        return True
    if value in ("false", "0", "no", "off"):
        return False
    raise ValueError(f"launch argument {name}:={text!r} must be true or false")


def node_parameters(params_file: str | os.PathLike, node: str,
                    overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The parameters a node gets from params_file: the ``/**`` section, then its own.

    Read here rather than handed to the node as ``--params-file`` so that a namespace
    does not stop the sections from matching (a ``recorder:`` section names /recorder only).
    """
    import yaml

    path = Path(params_file).expanduser()
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except OSError as err:
        raise ValueError(f"params_file {path} cannot be read: {err}") from err
    if not isinstance(doc, dict):
        raise ValueError(f"params_file {path}: expected '<node>: ros__parameters:' sections")
    out: dict[str, Any] = {}
    for key in ("/**", node, f"/{node}"):
        section = doc.get(key)
        if section is None:
            continue
        params = section.get("ros__parameters") if isinstance(section, dict) else None
        if not isinstance(params, dict):
            raise ValueError(f"params_file {path}: section {key!r} has no ros__parameters mapping")
        out.update(params)
    out.update(overrides or {})
    return out


def fully_qualified(namespace: str, name: str) -> str:
    """``/ns/name`` (or ``/name`` without a namespace)."""
    ns = namespace.strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"


def node_plan(args: dict[str, str], default_params_file: str) -> list[tuple[str, dict[str, Any]]]:
    """(executable, parameters) of every node to start, from the launch arguments' text."""
    def arg(name: str) -> str:
        return args.get(name, ARGUMENTS[name][0])

    params_file = arg("params_file") or default_params_file
    namespace = arg("namespace").strip("/")
    common = {"use_sim_time": as_bool("use_sim_time", arg("use_sim_time"))}
    extra: dict[str, dict[str, Any]] = {
        # the generator loads what the learner started here announces on its ~/model
        "generator": {"dry_run": as_bool("dry_run", arg("dry_run")),
                      "model_topic": fully_qualified(namespace, "learner") + "/model"},
    }
    names = ((SIM_NODE,) if as_bool("sim", arg("sim")) else ()) + NODES
    return [(name, node_parameters(params_file, name, {**common, **extra.get(name, {})}))
            for name in names]


def _nodes(context: Any) -> list:
    from ament_index_python.packages import get_package_share_directory
    from launch_ros.actions import Node

    args = {name: context.launch_configurations.get(name, default)
            for name, (default, _) in ARGUMENTS.items()}
    default = os.path.join(get_package_share_directory(PACKAGE), "config", "gmmkvs.yaml")
    namespace = args["namespace"].strip("/")
    return [
        Node(package=PACKAGE, executable=name, name=name, namespace=namespace or None,
             output="screen", parameters=[params])
        for name, params in node_plan(args, default)
    ]


def generate_launch_description():
    """The launch description ``ros2 launch gmmkvs_ros gmmkvs.launch.py`` runs."""
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, (default, text) in ARGUMENTS.items()),
        OpaqueFunction(function=_nodes),
    ])
