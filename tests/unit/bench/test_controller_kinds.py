"""The registry of controller kinds: what each kind needs of its axes' settings, checked before anything is opened."""

from __future__ import annotations

import pytest

from fibercouple.bench.lab import kinds
from fibercouple.bench.lab.kinds import ControllerKind, check_actuators, controller_groups, expected_model, kind_of
from fibercouple.config import Config, LabConfig, load_config
from fibercouple.errors import ConfigError

FOUR = ("m1x", "m1y", "m2x", "m2y")


def _lab(*axes: str) -> LabConfig:
    return load_config(None, [f"lab.actuators=[{', '.join(axes)}]"]).lab


def _chain(second: str = ", address=2") -> LabConfig:
    """m1x, m1y on the 8742 13991 at 127.0.0.1 (address 1), m2x, m2y on 13992 behind it."""
    axes = [
        f"{{name='{n}', kind='picomotor8742', serial='{s}', channel={c}, connection='127.0.0.1'{a}}}"
        for n, s, c, a in (
            ("m1x", "13991", 1, ", address=1"), ("m1y", "13991", 2, ", address=1"),
            ("m2x", "13992", 1, second), ("m2y", "13992", 2, second),
        )
    ]  # fmt: skip
    return _lab(*axes)


def test_each_built_in_kind_gives_its_model_and_a_given_model_wins() -> None:
    lab = _lab(
        "{name='m1x', serial='26004585'}",
        "{name='m1y', kind='kim101', serial='97101234', channel=1}",
        "{name='m2x', kind='picomotor8742', serial='13991', channel=1, connection='h'}",
        "{name='m2y', serial='26004586', model='KST201'}",
    )
    check_actuators(lab)
    assert [expected_model(a) for a in lab.actuators] == ["KST101", "KIM101", "8742", "KST201"]
    assert list(kinds.BUILT_IN) == ["kst101", "kim101", "picomotor8742"]


@pytest.mark.parametrize(
    ("axis", "message"),
    [
        ("{name='m1x', kind='kim101', serial='97101234'}", "axis m1x is a kim101 and needs its channel"),
        ("{name='m1x', serial='26004585', channel=2}", "axis m1x has channel = 2, but a kst101 drives one axis"),
        ("{name='m1x', serial='26004585', address=2}", "only a picomotor8742 is reached through a daisy chain"),
        (
            "{name='m1x', kind='kim100', serial='97101234', channel=1}",
            "axis m1x has kind = 'kim100', which no installed package provides; expected one of kst101, kim101, "
            "picomotor8742",
        ),
        ("{name='m1x', kind='picomotor8742', serial='1', channel=1}", "picomotor8742 and needs its connection"),
    ],
)
def test_an_axis_its_kind_cannot_take_is_refused_with_the_fix(axis: str, message: str) -> None:
    lab = _lab(axis)  # the schema takes it: the kind's rules are the registry's
    with pytest.raises(ConfigError, match=message):
        check_actuators(lab)


def test_a_daisy_chain_needs_one_address_a_controller_and_groups_as_one_link() -> None:
    check_actuators(_chain())
    assert [[a.name for a in group] for group in controller_groups(_chain())] == [list(FOUR)]
    with pytest.raises(ConfigError, match=r"share the connection '127\.0\.0\.1', a daisy chain, so each needs its"):
        check_actuators(_chain(second=""))
    with pytest.raises(ConfigError, match="have the address 1; each controller of a daisy chain needs its own"):
        check_actuators(_chain(second=", address=1"))
    cubes = _lab(*(f"{{name='{n}', serial='2600458{i}'}}" for i, n in enumerate(FOUR)))
    assert [len(group) for group in controller_groups(cubes)] == [1, 1, 1, 1]


def test_a_new_kind_is_one_registry_entry(monkeypatch: pytest.MonkeyPatch) -> None:
    toy = ControllerKind("toy2", "TOY2", "tests.integration.plugin_actuators:open_axes", channels=2)
    monkeypatch.setitem(kinds.BUILT_IN, "toy2", toy)
    lab = _lab("{name='m1x', kind='toy2', serial='T1', channel=2}")
    check_actuators(lab)
    assert kind_of(lab.actuators[0]) is toy and expected_model(lab.actuators[0]) == "TOY2"
    with pytest.raises(ConfigError, match="axis m1x has channel = 3, but a toy2 has 2 channels"):
        check_actuators(_lab("{name='m1x', kind='toy2', serial='T1', channel=3}"))


def test_a_registered_kind_needs_its_model_and_cannot_take_a_built_in_name(monkeypatch: pytest.MonkeyPatch) -> None:
    class EntryPoint:
        def __init__(self, name: str) -> None:
            self.name, self.value = name, "somewhere:open_axes"

    monkeypatch.setattr("importlib.metadata.entry_points", lambda group: [EntryPoint("fake"), EntryPoint("kst101")])
    assert kinds.controller_kinds()["kst101"] is kinds.BUILT_IN["kst101"]
    with pytest.raises(ConfigError, match=r"is a fake \(a registered kind\) and needs its model"):
        check_actuators(_lab("{name='m1x', kind='fake', serial='F1', channel=1}"))
    check_actuators(_lab("{name='m1x', kind='fake', serial='F1', channel=1, model='FAKE1'}"))


def test_opening_the_table_checks_the_kinds_before_it_locks_anything(monkeypatch: pytest.MonkeyPatch) -> None:
    from fibercouple.bench.lab import bench

    monkeypatch.setattr(bench, "lock_table", lambda cfg: pytest.fail("locked before the check"))
    lab = Config().lab.model_copy(update={"actuators": _lab("{name='m1x', kind='kim101', serial='9'}").actuators})
    with pytest.raises(ConfigError, match="needs its channel"):
        bench.open_lab_bench(lab)


def test_each_built_in_kind_states_its_step_and_where_it_comes_from() -> None:
    steps = {name: (kind.step_nm, kind.step_source) for name, kind in kinds.BUILT_IN.items()}
    assert steps["kst101"][0] == pytest.approx(0.4578, abs=1e-4)  # 2 184 533 microsteps per mm of a Z8/ZFS
    assert "2 184 533 per mm" in steps["kst101"][1]
    assert steps["kim101"][0] == 20.0 and steps["picomotor8742"][0] == 30.0
    assert all("nominal" in source for name, (_, source) in steps.items() if name != "kst101")
