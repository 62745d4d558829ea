"""ros/params.py: parameter table -> descriptors, validation at start-up and on set.

In-process nodes in a private Context (no graph traffic is needed: parameters are set
through the node's own API, which runs the same callbacks as a remote `ros2 param set`).
"""
from __future__ import annotations

from dataclasses import dataclass

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from gmmkvs_ros.ros.params import ParamSpec, ParameterBinding, ParameterError, positive

import rosgraph


@dataclass(frozen=True)
class Settings:
    rate: float
    count: int
    mode: str
    pose: tuple
    names: tuple
    lo: float
    hi: float


SPECS = (
    ParamSpec("rate", 200.0, "Hz", min=1.0, max=1000.0),
    ParamSpec("count", 3, "n", min=1, max=10),
    ParamSpec("mode", "manual", "m", choices=("manual", "auto")),
    ParamSpec("pose", [0.0] * 6, "q", length=6, min=-3.0, max=3.0),
    ParamSpec("names", [], "extra names", kind="str_list"),
    ParamSpec("lo", 0.1, "lower", check=positive("lo")),
    ParamSpec("hi", 1.0, "upper"),
    ParamSpec("fixed", "x", "read-only", read_only=True),
)


def _order(values):
    return None if values["lo"] < values["hi"] else f"lo ({values['lo']}) must be below hi ({values['hi']})"


@pytest.fixture()
def make():
    ctx = Context()
    dom = rosgraph.allocate_domain_id()
    rclpy.init(context=ctx, domain_id=dom, signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    changes = []

    def build(**overrides):
        node = Node("common_test", context=ctx, start_parameter_services=False,
                    parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        nodes.append(node)
        binding = ParameterBinding(node, SPECS, Settings, cross_check=_order,
                                   on_change=changes.append)
        return node, binding, changes

    yield build
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown(context=ctx)
    rosgraph.release_domain_id(dom)


def test_descriptors_carry_ranges_choices_and_read_only(make):
    node, binding, _ = make()
    d = {n: node.describe_parameter(n) for n in ("rate", "count", "mode", "pose", "fixed")}
    assert d["rate"].floating_point_range[0].from_value == 1.0
    assert d["rate"].floating_point_range[0].to_value == 1000.0
    assert d["count"].integer_range[0].to_value == 10
    assert "manual, auto" in d["mode"].additional_constraints
    assert "exactly 6 elements" in d["pose"].additional_constraints
    assert d["fixed"].read_only and d["rate"].description == "Hz"
    assert binding.settings == Settings(200.0, 3, "manual", (0.0,) * 6, (), 0.1, 1.0)


def test_every_bad_startup_value_is_named_at_once(make):
    with pytest.raises(ParameterError) as err:
        make(rate=5000.0, mode="sometimes", pose=[0.0] * 5, lo=-1.0)
    text = str(err.value)
    for part in ("rate", "1000.0", "mode='sometimes' is not allowed; use one of: manual, auto",
                 "pose has 5 elements; give exactly 6", "lo=-1.0 must be greater than 0",
                 "config/gmmkvs.yaml"):
        assert part in text


def test_wrong_type_and_cross_check_at_startup(make):
    with pytest.raises(ParameterError, match="rate has the wrong type"):
        make(rate=50)
    with pytest.raises(ParameterError, match=r"lo \(2.0\) must be below hi \(1.0\)"):
        make(lo=2.0)


def test_runtime_sets_validated_then_applied(make):
    node, binding, changes = make(names=["a", "b"])
    assert binding.settings.names == ("a", "b")
    bad = node.set_parameters([Parameter("count", value=11)])[0]
    assert not bad.successful
    bad = node.set_parameters([Parameter("pose", value=[0.0, 0.0, 0.0, 0.0, 0.0, 9.0])])[0]
    assert not bad.successful and "pose[5]=9.0 is above the maximum 3.0" in bad.reason
    bad = node.set_parameters([Parameter("hi", value=0.05)])[0]
    assert not bad.successful and "must be below hi" in bad.reason
    bad = node.set_parameters([Parameter("fixed", value="y")])[0]
    assert not bad.successful
    assert binding.settings.count == 3 and changes == []
    ok = node.set_parameters_atomically([Parameter("lo", value=2.0), Parameter("hi", value=3.0)])
    assert ok.successful
    assert binding.settings.lo == 2.0 and binding.settings.hi == 3.0
    assert changes and changes[-1] is binding.settings


def test_settings_class_generated_from_the_table():
    from dataclasses import FrozenInstanceError, fields

    from gmmkvs_ros.ros.params import check_settings, settings_from

    @settings_from(SPECS)
    class Generated:
        """Only methods here: fields and defaults come from SPECS."""

        def span(self):
            return self.hi - self.lo

    assert [f.name for f in fields(Generated)] == [s.name for s in SPECS]
    g = Generated()
    assert g.rate == 200.0 and g.pose == (0.0,) * 6 and g.names == () and g.span() == 0.9
    with pytest.raises(FrozenInstanceError):
        g.rate = 1.0
    assert Generated.PARAM_SPECS == SPECS
    assert check_settings(g) == []
    assert check_settings(Generated(rate=0.5, mode="x")) == [
        "rate=0.5 is below the minimum 1.0",
        "mode='x' is not allowed; use one of: manual, auto"]
    with pytest.raises(TypeError, match="rate"):
        settings_from(SPECS)(type("Twice", (), {"__annotations__": {"rate": float}}))


def test_table_backed_spec_uses_the_constraint_table():
    from gmmkvs_ros.learning.params import TRAJECTORY_MODEL_CONSTRAINTS as T

    k = ParamSpec("k_max", 15, "k", table=T)
    theta = ParamSpec("theta", "auto", "t", table=T)
    assert "an integer in [1, 50]" in k.descriptor().additional_constraints
    assert not k.descriptor().integer_range  # rclpy's own range text would come first
    assert k.validate(0) == "k_max=0 is not valid; it must be an integer in [1, 50]"
    assert theta.validate("0.5") is None and theta.validate(" AUTO ") is None
    assert theta.validate("-1") == ("theta=-1.0 is not valid; it must be 'auto' or a finite "
                                    "number > 0")
    with pytest.raises(ValueError, match="bounds come from its table"):
        ParamSpec("k_max", 15, "k", table=T, max=9)
