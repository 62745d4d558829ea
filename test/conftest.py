"""Test-wide settings. DDS must stay on loopback: set before anything can import rclpy.

* ROS_DOMAIN_ID: never the one ``make demo`` uses (37): when it is unset or 37, the tests
  take a free id from :func:`gmmkvs_ros.ros.graph.allocate_domain_id` (which never returns
  37 nor the benchmarks' ids), so a demo running on the same machine and the suite never
  meet. Each graph test module allocates its own id on top.
* Hypothesis profiles (test/hypothesis_profiles.py): ``ci`` by default (derandomized),
  ``bench`` with GMMKVS_HYPOTHESIS_PROFILE=bench (random, ten times the examples).
"""
import os

import pytest

import hypothesis_profiles  # noqa: F401  (registers and loads the profile)
from gmmkvs_ros.ros.graph import DEMO_DOMAIN_ID, allocate_domain_id

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if os.environ.get("ROS_DOMAIN_ID", "") in ("", str(DEMO_DOMAIN_ID)):
    os.environ["ROS_DOMAIN_ID"] = str(allocate_domain_id())
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def control_msgs_env() -> dict:
    """The test-only control_msgs (FollowJointTrajectory), built once and hash-checked.

    Built by test/build_interfaces.py into the gitignored .cache/interfaces/ (about 20-40 s
    the first time, then reused across sessions). The returned PYTHONPATH, LD_LIBRARY_PATH
    and AMENT_PREFIX_PATH are also set in os.environ, so node processes started afterwards
    import it too.
    """
    from build_interfaces import activate, ensure_control_msgs

    return activate(ensure_control_msgs())


@pytest.fixture(scope="module")
def domain() -> int:
    """A ROS_DOMAIN_ID of this test module's own (a graph per module), released after it."""
    import rosgraph

    dom = rosgraph.allocate_domain_id()
    yield dom
    rosgraph.release_domain_id(dom)
    rosgraph.fastdds_shm_clean()  # of nodes a test SIGKILLed


@pytest.fixture(scope="module")
def probe(request, domain):
    """The module's client node on ``domain`` (named after the module, e.g. learner_probe)."""
    import rosgraph

    name = request.module.__name__.rsplit(".", 1)[-1].removeprefix("test_") + "_probe"
    with rosgraph.Probe(domain, name=name) as p:
        yield p


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "ends_module_nodes: the test stops the nodes its module's fixtures share (a SIGTERM "
        "check); it runs after the other tests of its module whatever the order")


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Repeat the order's seed after the results (``-q`` hides pytest-randomly's header)."""
    seed = getattr(config.option, "randomly_seed", None)
    if seed is not None and config.pluginmanager.hasplugin("randomly"):
        terminalreporter.write_line(f"test order: --randomly-seed={seed} replays it "
                                    f"(make test SEED={seed})")


def _file(item) -> str:
    return item.nodeid.split("::", 1)[0]


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(session, config, items):
    """After pytest-randomly's shuffle: within each module's run of tests, the ones that
    end the shared nodes go last (everything else keeps its random order)."""
    out, group = [], []
    for item in items + [None]:
        if group and (item is None or _file(item) != _file(group[0])):
            out += [i for i in group if not i.get_closest_marker("ends_module_nodes")]
            out += [i for i in group if i.get_closest_marker("ends_module_nodes")]
            group = []
        if item is not None:
            group.append(item)
    items[:] = out
