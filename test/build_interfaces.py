"""Build the test-only ``control_msgs`` interface package once and reuse it.

control_msgs (FollowJointTrajectory) is not on PyPI, but the ROS 2 interface toolchain
(ament_cmake, rosidl generators, colcon-cmake) is. This module

1. installs the toolchain wheels when they are missing (the ``interfaces`` extra of
   setup.py, which ``make test`` installs anyway),
2. replaces the wheel builder's paths (``/opt/python/cpXY-cpXY/...``) in the venv's CMake
   export files with this interpreter's include directory and the venv's site-packages
   (CMake refuses non-existent include paths),
3. ``colcon build``\\ s test/interfaces/control_msgs into ``.cache/interfaces/<key>/``
   (gitignored), where the key hashes the definitions, the interpreter and the venv, so a
   later session with the same definitions reuses the build,
4. checks that the built type hashes equal those of Jazzy's control_msgs 5.8.0: equal
   hashes mean the real joint_trajectory_controller and our nodes speak the same type.

Use it from a test (``conftest.py`` fixture ``control_msgs_env``), from ``make demo``
(``gmmkvs demo`` calls :func:`ensure_control_msgs`) or as a script::

    .venv/bin/python test/build_interfaces.py          # prints the env to export

On a robot none of this is used: control_msgs comes from ``ros-jazzy-control-msgs``.
"""
from __future__ import annotations

import fcntl
import hashlib
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import time
from pathlib import Path
from typing import Mapping

REPO = Path(__file__).resolve().parent.parent
DEFINITIONS = REPO / "test" / "interfaces"
PACKAGE = "control_msgs"
CACHE = REPO / ".cache" / "interfaces"
EXTRA = "interfaces"

#: Type hashes of Jazzy's control_msgs 5.8.0 (../shared/facts/follow_joint_trajectory.md).
JAZZY_HASHES = {
    "control_msgs/action/FollowJointTrajectory":
        "RIHS01_738ebcb7a2d7cfa42f9f1001cc99ce3a4383d1cfe508015d9be8485e4b1c66f6",
    "control_msgs/action/FollowJointTrajectory_Goal":
        "RIHS01_8a9060704b269608f5a340934cc26e66869dd14bdac29e2e7fd9ec8b9882d205",
}

# The manylinux wheel builder's interpreter (e.g. /opt/python/cp311-cp311/...).
_BUILDER_INCLUDE = re.compile(r"/opt/python/cp\d+-cp\d+[a-z]*/include/python\d+\.\d+[a-z]*")
_BUILDER_SITE = re.compile(r"/opt/python/cp\d+-cp\d+[a-z]*/lib/python\d+\.\d+[a-z]*/site-packages")


class InterfaceBuildError(RuntimeError):
    """The interface package could not be built or is not the Jazzy type."""


def toolchain_requirements() -> list[str]:
    """Requirements of the ``interfaces`` extra of the installed gmmkvs_ros (one list: setup.py)."""
    try:
        reqs = importlib.metadata.requires("gmmkvs_ros") or []
    except importlib.metadata.PackageNotFoundError as err:
        raise InterfaceBuildError(
            "gmmkvs_ros is not installed in this interpreter; run `make venv` first") from err
    out = []
    for req in reqs:
        spec, _, marker = req.partition(";")
        if re.search(r"""extra\s*==\s*["']%s["']""" % EXTRA, marker):
            out.append(spec.strip())
    if not out:
        raise InterfaceBuildError(f"setup.py of gmmkvs_ros has no '{EXTRA}' extra")
    return out


def _toolchain_present(prefix: Path) -> bool:
    try:
        import colcon_cmake  # noqa: F401
    except ImportError:
        return False
    return all((prefix / "share" / pkg / "cmake").is_dir() for pkg in (
        "ament_cmake", "rosidl_default_generators", "python_cmake_module",
        "rosidl_typesupport_fastrtps_c"))


def ensure_toolchain(prefix: Path = Path(sys.prefix)) -> bool:
    """pip-install the toolchain wheels if missing; True when something was installed."""
    if _toolchain_present(prefix):
        return False
    reqs = toolchain_requirements()
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", *reqs],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0 or not _toolchain_present(prefix):
        raise InterfaceBuildError(
            f"installing the interface toolchain ({' '.join(reqs)}) failed:\n{proc.stderr[-3000:]}")
    return True


def patch_cmake_paths(prefix: Path = Path(sys.prefix)) -> int:
    """Point the wheels' CMake files at this interpreter; returns the number of files changed.

    Idempotent: files without a builder path are left alone.
    """
    from gmmkvs_ros.data.fileio import atomic_write_text

    paths = sysconfig.get_paths()
    include, site = paths["include"], paths["purelib"]
    if not Path(include, "Python.h").is_file():
        raise InterfaceBuildError(
            f"Python.h not found in {include}: install the Python development headers")
    changed = 0
    for path in (prefix / "share").rglob("*.cmake"):
        text = path.read_text(errors="surrogateescape")
        if "/opt/python/" not in text:
            continue
        new = _BUILDER_SITE.sub(site, _BUILDER_INCLUDE.sub(include, text))
        if new != text:
            atomic_write_text(path, new)
            changed += 1
    return changed


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "-"


def definitions_key() -> str:
    """Hash of the definitions, the interpreter, the venv and the ROS runtime (the cache key)."""
    h = hashlib.sha256()
    for path in sorted(p for p in (DEFINITIONS / PACKAGE).rglob("*") if p.is_file()):
        h.update(str(path.relative_to(DEFINITIONS)).encode() + b"\0" + path.read_bytes() + b"\0")
    h.update(f"{sys.version_info[:2]}|{Path(sys.prefix).resolve()}|{_version('ros-rclpy')}|"
             f"{_version('ros-rosidl-generator-py')}".encode())
    return h.hexdigest()[:16]


def site_dir(install: Path) -> Path:
    """site-packages of the built package in ``install``."""
    v = sys.version_info
    return install / PACKAGE / "lib" / f"python{v.major}.{v.minor}" / "site-packages"


def built_hashes(install: Path) -> dict[str, str]:
    """Type hashes recorded by rosidl in the built package's type description."""
    desc = install / PACKAGE / "share" / PACKAGE / "action" / "FollowJointTrajectory.json"
    doc = json.loads(desc.read_text())
    return {h["type_name"]: h["hash_string"] for h in doc["type_hashes"]}


def check_hashes(install: Path) -> None:
    """Raise :class:`InterfaceBuildError` unless the built hashes equal Jazzy's."""
    got = built_hashes(install)
    wrong = {name: got.get(name) for name, want in JAZZY_HASHES.items() if got.get(name) != want}
    if wrong:
        raise InterfaceBuildError(
            f"built {PACKAGE} is not Jazzy's type: {wrong} (want {JAZZY_HASHES}); "
            f"compare the fields in {DEFINITIONS / PACKAGE} with the facts' field table")


def _colcon(workspace: Path) -> None:
    prefix = Path(sys.prefix)
    env = dict(os.environ)
    for var in ("COLCON_PREFIX_PATH", "PYTHONPATH"):
        env.pop(var, None)
    env.update({
        "AMENT_PREFIX_PATH": str(prefix),
        "CMAKE_PREFIX_PATH": str(prefix),
        "VIRTUAL_ENV": str(prefix),
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}",
        "HOME": str(workspace),  # colcon writes a settings folder in HOME
    })
    src = workspace / "src"
    shutil.copytree(DEFINITIONS / PACKAGE, src / PACKAGE)
    cmd = [
        str(Path(sys.executable).parent / "colcon"), "--log-base", str(workspace / "log"),
        "build", "--base-paths", str(src), "--build-base", str(workspace / "build"),
        "--install-base", str(workspace / "install"),
        "--cmake-args", "-DBUILD_TESTING=OFF", f"-DPython3_EXECUTABLE={sys.executable}",
        # the Python extension finds the package's own libraries without LD_LIBRARY_PATH
        # (the loader reads that variable only at process start, too late for the probe)
        f"-DCMAKE_INSTALL_RPATH={workspace / 'install' / PACKAGE / 'lib'}",
    ]
    proc = subprocess.run(cmd, cwd=workspace, env=env, capture_output=True, text=True,
                          timeout=900, check=False)
    if proc.returncode != 0:
        raise InterfaceBuildError(
            f"colcon build of {PACKAGE} failed (exit {proc.returncode}); log in "
            f"{workspace / 'log'}:\n{proc.stdout[-5000:]}\n{proc.stderr[-3000:]}")


def ensure_control_msgs(verbose: bool = False) -> Path:
    """The install space holding the hash-checked control_msgs; builds it on first use.

    Safe across parallel processes (an exclusive lock on the cache folder). A failed or
    interrupted build leaves no ``complete`` stamp and is redone next time.
    """
    key = definitions_key()
    workspace = CACHE / key
    stamp = workspace / "complete.json"
    install = workspace / "install"
    if stamp.is_file():
        check_hashes(install)
        return install
    CACHE.mkdir(parents=True, exist_ok=True)
    with open(CACHE / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if stamp.is_file():  # built by another process while we waited
            check_hashes(install)
            return install
        t0 = time.monotonic()
        installed = ensure_toolchain()
        patched = patch_cmake_paths()
        shutil.rmtree(workspace, ignore_errors=True)
        workspace.mkdir(parents=True)
        _colcon(workspace)
        check_hashes(install)
        from gmmkvs_ros.data.fileio import atomic_write_text

        info = {"key": key, "seconds": round(time.monotonic() - t0, 1),
                "toolchain_installed": installed, "cmake_files_patched": patched,
                "hashes": built_hashes(install)}
        atomic_write_text(stamp, json.dumps(info, indent=2))
        if verbose:
            print(f"built {PACKAGE} in {info['seconds']} s ({patched} CMake files patched)",
                  file=sys.stderr)
    return install


def interface_env(install: Path, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """PYTHONPATH, LD_LIBRARY_PATH and AMENT_PREFIX_PATH making ``install`` usable.

    Each is prepended to its value in ``base`` (default: ``os.environ``), so the venv's
    own library path (set by the ROS wheels' bootstrapper) stays.
    """
    base = os.environ if base is None else base
    pkg = install / PACKAGE
    add = {"PYTHONPATH": site_dir(install), "LD_LIBRARY_PATH": pkg / "lib",
           "AMENT_PREFIX_PATH": pkg}
    out = {}
    for var, path in add.items():
        rest = [p for p in base.get(var, "").split(os.pathsep) if p and p != str(path)]
        if var == "AMENT_PREFIX_PATH" and str(sys.prefix) not in rest:
            rest.append(str(sys.prefix))
        out[var] = os.pathsep.join([str(path), *rest])
    return out


def activate(install: Path) -> dict[str, str]:
    """Make ``install`` importable here and in every child process; returns the variables."""
    env = interface_env(install)
    os.environ.update(env)  # children inherit; rcpputils reads LD_LIBRARY_PATH at call time
    site = str(site_dir(install))
    if site not in sys.path:
        sys.path.insert(0, site)
    return env


def main() -> int:
    """Build (or reuse) and print ``export`` lines for a shell."""
    try:
        install = ensure_control_msgs(verbose=True)
    except InterfaceBuildError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    import shlex

    for var, value in interface_env(install).items():
        print(f"export {var}={shlex.quote(value)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
