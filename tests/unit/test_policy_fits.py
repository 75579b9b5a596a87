"""Policy.fits: the one shape check of evaluate, compare and hold."""

from __future__ import annotations

from fibercouple.env import make_env
from fibercouple.episodes.policy import HoldPolicy
from tests.conftest import make_cfg


class _Shaped(HoldPolicy):
    name = "run@100"

    def __init__(self, shape: tuple[int, ...]) -> None:
        self._shape = shape

    @property
    def observation_shape(self) -> tuple[int, ...] | None:
        return self._shape


def test_a_policy_fits_the_env_whose_observation_it_takes() -> None:
    env = make_env(make_cfg())
    shape = env.observation_space.shape
    assert HoldPolicy().fits(env) is None  # reads no observation: fits any
    assert _Shaped(shape).fits(env) is None
    assert _Shaped((3,)).fits(env) == f"run@100 observes shape (3,), this configuration gives {shape}"
