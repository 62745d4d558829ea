"""Packaging: ``colcon build`` of the package, then each installed node started as ``ros2 run`` would.

The ``ros2`` CLI is not installable from PyPI here, so the test does what ``ros2 run
gmmkvs_ros <node>`` does: find the package prefix through ament_index_python
(``AMENT_PREFIX_PATH`` = the install prefix, as ``source install/setup.bash`` sets it) and
execute ``<prefix>/lib/gmmkvs_ros/<node>`` with the installed params file.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rosgraph import Probe, allocate_domain_id, ros_env, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]

REPO = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
NODES = ("recorder", "learner", "generator", "sim_arm")
PKG = "gmmkvs_ros"
#: One non-default value per node, written into the params file the nodes start with.
CHANGED = {
    "recorder": ("min_duration", 1.25),
    "sim_arm": ("hand_guided_speed", 1.75),
    "learner": ("k_max", 11),
    "generator": ("stop_duration", 0.35),
}


def _source_files() -> list[str]:
    """Files of the work tree a clone would hold (tracked + new, not ignored)."""
    out = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True,
        text=True, check=True,
    ).stdout.split("\n")
    return [f for f in out if f and (REPO / f).is_file()]


def _build_env(home: Path) -> dict[str, str]:
    env = dict(os.environ)
    # A clean shell with the venv first on PATH: nothing from a previous install leaks in.
    for var in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "PYTHONPATH", "CMAKE_PREFIX_PATH"):
        env.pop(var, None)
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    env["HOME"] = str(home)
    return env


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ws = tmp_path_factory.mktemp("colcon_ws")
    src = ws / "src" / PKG
    for rel in _source_files():
        dest = src / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, dest)
    t0 = time.monotonic()
    proc = subprocess.run(
        [str(VENV_BIN / "colcon"), "build", "--event-handlers", "console_direct+"],
        cwd=ws, env=_build_env(ws), capture_output=True, text=True, timeout=600, check=False,
    )
    print(f"colcon build: {time.monotonic() - t0:.1f} s")
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return ws


def _run_env(ws: Path, domain_id: int, underlay: dict[str, str] | None = None) -> dict[str, str]:
    """As after sourcing install/setup.bash; ``underlay``: an interface package beneath it
    (control_msgs, which apt provides on a robot)."""
    prefix = ws / "install" / PKG
    site = prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    below = underlay or {}

    def chain(first: Path, var: str) -> str:
        return os.pathsep.join([str(first)] + ([below[var]] if below.get(var) else []))

    env = ros_env(domain_id, {
        "AMENT_PREFIX_PATH": chain(prefix, "AMENT_PREFIX_PATH"),
        "PYTHONPATH": chain(site, "PYTHONPATH"),
        "HOME": str(ws / "home"),  # nodes default to ~/...; keep the user's home clean
    })
    if below.get("LD_LIBRARY_PATH"):
        env["LD_LIBRARY_PATH"] = below["LD_LIBRARY_PATH"]
    env.pop("GMMKVS_SHARE_DIR", None)
    (ws / "home").mkdir(exist_ok=True)
    return env


def test_build_installs_executables_and_data(workspace: Path) -> None:
    prefix = workspace / "install" / PKG
    for node in NODES:
        exe = prefix / "lib" / PKG / node
        assert exe.is_file(), f"missing {exe}"
        assert os.access(exe, os.X_OK), f"{exe} is not executable"
    share = prefix / "share" / PKG
    assert (share / "package.xml").is_file()
    assert (share / "config" / "gmmkvs.yaml").is_file()
    assert (share / "config" / "aubo_c5.urdf").is_file()
    assert (share / "launch" / "gmmkvs.launch.py").is_file()
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PKG).is_file()


def test_installed_package_resolves_from_install_space(workspace: Path) -> None:
    """The installed code and data are used, not the source tree's editable install."""
    env = _run_env(workspace, 0)
    probe = (
        "import gmmkvs_ros, gmmkvs_ros.data.paths as p\n"
        "from ament_index_python.packages import get_package_prefix\n"
        "print(get_package_prefix('gmmkvs_ros')); print(gmmkvs_ros.__file__); print(p.share_dir())\n"
    )
    # cwd outside the source tree: `python -c` puts the cwd first on sys.path
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True,
                         timeout=60, check=True, cwd=workspace).stdout.split()
    prefix = str(workspace / "install" / PKG)
    assert out[0] == prefix
    assert out[1].startswith(prefix), out[1]
    assert out[2] == str(Path(prefix) / "share" / PKG)


def test_installed_nodes_start_with_params_file_and_exit_0_on_sigterm(
        workspace: Path, control_msgs_env: dict) -> None:
    domain = allocate_domain_id()
    # the default params file executes through FollowJointTrajectory: control_msgs needed
    env = _run_env(workspace, domain, control_msgs_env)
    # As `ros2 run`: the package prefix comes from the ament index, then lib/<pkg>/<exe>.
    prefix = Path(subprocess.run(
        [sys.executable, "-c",
         "from ament_index_python.packages import get_package_prefix as g; print(g('gmmkvs_ros'))"],
        env=env, capture_output=True, text=True, timeout=60, check=True, cwd=workspace,
    ).stdout.strip())
    installed = prefix / "share" / PKG / "config" / "gmmkvs.yaml"
    # The installed params file with a few values changed, so the test sees it applied.
    import yaml

    doc = yaml.safe_load(installed.read_text())
    for node, (name, value) in CHANGED.items():
        doc[node]["ros__parameters"][name] = value
    params = workspace / "params.yaml"
    params.write_text(yaml.safe_dump(doc))
    logs = workspace / "logs"
    logs.mkdir(exist_ok=True)
    procs: dict[str, tuple[subprocess.Popen, Path]] = {}
    probe = Probe(domain, name="colcon_probe")
    try:
        t0 = time.monotonic()
        for node in NODES:
            log = logs / f"{node}.log"
            with open(log, "wb") as fh:
                procs[node] = (subprocess.Popen(
                    [str(prefix / "lib" / PKG / node), "--ros-args", "--params-file", str(params)],
                    env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True,
                    cwd=workspace,
                ), log)

        def all_up() -> bool:
            for node, (proc, log) in procs.items():
                assert proc.poll() is None, f"{node} exited {proc.returncode}:\n{log.read_text()}"
            names = set(probe.node.get_node_names())
            return all(n in names for n in NODES)

        wait_until(all_up, timeout=90, what="all four installed nodes in the graph")
        startup = time.monotonic() - t0
        print(f"four installed nodes up in {startup:.1f} s")
        for node, (name, value) in CHANGED.items():
            got = probe.get_parameters(node, [name])[name]
            assert got == value, f"{node}.{name} = {got!r}, params file says {value!r}"
        for node, (proc, log) in procs.items():
            proc.send_signal(signal.SIGTERM)
        for node, (proc, log) in procs.items():
            rc = proc.wait(timeout=30)
            assert rc == 0, f"{node} exited {rc} on SIGTERM:\n{log.read_text()}"
    finally:
        for proc, _ in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
        probe.close()
