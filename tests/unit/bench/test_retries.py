"""Retries end in bounded time: at most ``lab.retries`` = 10, each wait at most 5 s, refused above with a sentence."""

from __future__ import annotations

import pytest

from fibercouple.bench.lab import bench as lab_bench
from fibercouple.config import Config
from fibercouple.errors import DeviceError
from tests.conftest import make_cfg


def test_the_wait_between_retries_doubles_up_to_five_seconds(monkeypatch: pytest.MonkeyPatch) -> None:
    waits: list[float] = []
    monkeypatch.setattr(lab_bench.time, "sleep", waits.append)
    cfg = make_cfg("lab.retries=10", "lab.retry_backoff_s=0.5").lab
    tries: list[int] = []

    def silent() -> None:
        tries.append(1)
        raise DeviceError("actuator m1x (KST101 26000001)", "no answer within 1 s")

    with pytest.raises(DeviceError, match="connecting failed 11 times"):
        lab_bench._open_with_retries(cfg, None, silent)
    assert len(tries) == 11 and waits == [0.5, 1.0, 2.0, 4.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]


@pytest.mark.parametrize(
    ("setting", "words"),
    [
        ("lab.retries=11", "lab.retries"),
        ("lab.retry_backoff_s=6", "lab.retry_backoff_s"),
        ("lab.retries=-1", "lab.retries"),
    ],
)
def test_unbounded_retries_are_refused_naming_the_setting(setting: str, words: str) -> None:
    with pytest.raises(Exception, match=words.replace(".", r"\.")):
        make_cfg(setting)
    assert Config().lab.retries == 3
