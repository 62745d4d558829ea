"""launch/gmmkvs.launch.py: what can be checked without ``ros2 launch`` (not installable here).

The file compiles and imports without the launch packages (they are imported inside its
functions); its arguments are the documented ones; every executable it starts is a
console script of setup.py; every parameter it hands a node exists in that node's
parameter table; setup.py installs it to share/gmmkvs_ros/launch. Running the launch
description itself needs launch/launch_ros and is skipped when they are missing.
"""
from __future__ import annotations

import ast
import importlib
import importlib.util
import os
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent
LAUNCH_FILE = REPO / "launch" / "gmmkvs.launch.py"
CONFIG = REPO / "config" / "gmmkvs.yaml"
#: Parameters every rclpy node declares itself.
BUILT_IN_PARAMETERS = {"use_sim_time"}


@pytest.fixture(scope="module")
def launch_module():
    spec = importlib.util.spec_from_file_location("gmmkvs_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    dont_write = sys.dont_write_bytecode
    sys.dont_write_bytecode = True  # no __pycache__ in launch/ (setup.py installs launch/*)
    try:
        spec.loader.exec_module(module)
    finally:
        sys.dont_write_bytecode = dont_write
    return module


@pytest.fixture(scope="module")
def setup_kwargs() -> dict[str, Any]:
    """The keyword arguments setup.py passes to setuptools.setup (run with setup replaced)."""
    import setuptools

    captured: dict[str, Any] = {}
    real = setuptools.setup
    cwd = os.getcwd()
    setuptools.setup = lambda **kw: captured.update(kw)
    try:
        os.chdir(REPO)  # setup.py globs relative paths
        code = compile((REPO / "setup.py").read_text(), str(REPO / "setup.py"), "exec")
        exec(code, {"__name__": "__main__", "__file__": str(REPO / "setup.py")})
    finally:
        setuptools.setup = real
        os.chdir(cwd)
    assert captured, "setup.py did not call setuptools.setup"
    return captured


def _console_scripts(kwargs: dict[str, Any]) -> dict[str, str]:
    return dict(e.replace(" ", "").split("=", 1) for e in kwargs["entry_points"]["console_scripts"])


def _parameter_names(executable: str, kwargs: dict[str, Any]) -> set[str]:
    """Names in the parameter tables (tuples of ParamSpec) a console script's node declares.

    The node module's own table, plus those of the gmmkvs_ros.ros.nodes modules whose classes
    it uses (the generator's execution parameters live in ros/nodes/_execution.py).
    """
    from gmmkvs_ros.ros.params import ParamSpec

    module = importlib.import_module(_console_scripts(kwargs)[executable].split(":")[0])
    related = {module}
    for value in vars(module).values():
        name = getattr(value, "__module__", None)
        if isinstance(name, str) and name.startswith("gmmkvs_ros.ros.nodes.") and name in sys.modules:
            related.add(sys.modules[name])
    names: set[str] = set()
    own = 0
    for mod in related:
        for value in vars(mod).values():
            if isinstance(value, tuple) and value and all(isinstance(s, ParamSpec) for s in value):
                names |= {spec.name for spec in value}
                own += mod is module
    assert own >= 1, f"{module.__name__} has no ParamSpec table"
    return names


def test_launch_file_compiles() -> None:
    compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), "exec")


def test_arguments_are_the_documented_ones(launch_module) -> None:
    assert set(launch_module.ARGUMENTS) == {"params_file", "use_sim_time", "namespace",
                                            "dry_run", "sim"}
    # every argument the file reads by name is declared
    tree = ast.parse(LAUNCH_FILE.read_text())
    read = {node.args[0].value for node in ast.walk(tree)
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
            and node.func.id in ("arg", "as_bool") and node.args
            and isinstance(node.args[0], ast.Constant)}
    assert read and read <= set(launch_module.ARGUMENTS), read - set(launch_module.ARGUMENTS)
    for name, (default, text) in launch_module.ARGUMENTS.items():
        assert text, f"argument {name} has no description"
        if name in ("use_sim_time", "dry_run", "sim"):
            assert launch_module.as_bool(name, default) is False


def test_every_executable_is_a_console_script(launch_module, setup_kwargs) -> None:
    scripts = _console_scripts(setup_kwargs)
    for name in (*launch_module.NODES, launch_module.SIM_NODE):
        assert name in scripts, f"launch starts {name!r}, which setup.py does not install"
        module, func = scripts[name].split(":")
        assert callable(getattr(importlib.import_module(module), func))
    assert launch_module.NODES == ("recorder", "learner", "generator")


@pytest.mark.parametrize("args", [
    {},
    {"sim": "true", "dry_run": "true", "use_sim_time": "true", "namespace": "/arm1/"},
])
def test_every_parameter_given_to_a_node_exists(launch_module, setup_kwargs, args) -> None:
    plan = launch_module.node_plan(args, str(CONFIG))
    names = [name for name, _ in plan]
    expected = (["sim_arm"] if args.get("sim") == "true" else []) + ["recorder", "learner", "generator"]
    assert names == expected
    config = yaml.safe_load(CONFIG.read_text())
    for name, params in plan:
        known = _parameter_names(name, setup_kwargs) | BUILT_IN_PARAMETERS
        unknown = set(params) - known
        assert not unknown, f"launch gives {name} parameters it does not declare: {unknown}"
        # the node's section of the params file arrives unchanged, except the overrides
        for key, value in config[name]["ros__parameters"].items():
            if key not in ("dry_run", "model_topic"):
                assert params[key] == value, (name, key)
        assert params["use_sim_time"] is (args.get("use_sim_time") == "true")
    generator = dict(plan)["generator"]
    assert generator["dry_run"] is (args.get("dry_run") == "true")
    ns = args.get("namespace", "").strip("/")
    assert generator["model_topic"] == (f"/{ns}/learner/model" if ns else "/learner/model")


def test_params_file_argument_and_wildcard_section(launch_module, tmp_path) -> None:
    own = tmp_path / "mine.yaml"
    own.write_text(yaml.safe_dump({
        "/**": {"ros__parameters": {"diagnostics_period": 2.0}},
        "learner": {"ros__parameters": {"k_max": 9, "diagnostics_period": 3.0}},
    }))
    plan = dict(launch_module.node_plan({"params_file": str(own)}, str(CONFIG)))
    assert plan["learner"]["k_max"] == 9 and plan["learner"]["diagnostics_period"] == 3.0
    assert plan["generator"]["diagnostics_period"] == 2.0  # wildcard only
    assert "k_max" not in plan["generator"]


def test_bad_arguments_are_refused_with_their_name(launch_module, tmp_path) -> None:
    with pytest.raises(ValueError, match="dry_run"):
        launch_module.node_plan({"dry_run": "maybe"}, str(CONFIG))
    with pytest.raises(ValueError, match="cannot be read"):
        launch_module.node_plan({"params_file": str(tmp_path / "missing.yaml")}, str(CONFIG))
    bad = tmp_path / "bad.yaml"
    bad.write_text("generator: {dry_run: true}\n")
    with pytest.raises(ValueError, match="ros__parameters"):
        launch_module.node_plan({"params_file": str(bad)}, str(CONFIG))


def test_setup_installs_the_launch_file_and_its_default_params(setup_kwargs) -> None:
    data = {dest: list(files) for dest, files in setup_kwargs["data_files"]}
    assert "launch/gmmkvs.launch.py" in data.get("share/gmmkvs_ros/launch", [])
    assert "config/gmmkvs.yaml" in data.get("share/gmmkvs_ros/config", [])
    for files in data.values():
        assert not any("__pycache__" in f for f in files), files


def test_launch_description_builds_when_launch_is_installed(launch_module) -> None:
    pytest.importorskip("launch")
    pytest.importorskip("launch_ros")
    from launch.actions import DeclareLaunchArgument

    description = launch_module.generate_launch_description()
    declared = {e.name for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    assert declared == set(launch_module.ARGUMENTS)
