from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fibercouple.bench import SafetyGuard, make_guard, make_virtual_bench
from fibercouple.config import Config, load_config
from fibercouple.env import FiberCouplingEnv, ResetError, ResetProcedure, make_env
from fibercouple.errors import ConfigError
from tests.conftest import make_cfg

MU = np.array(Config().testbed.centre_steps)
SIGMA = np.array(Config().testbed.width_steps)


def _setup(*overrides: str, seed: int = 0) -> tuple[Config, SafetyGuard, ResetProcedure]:
    cfg = make_cfg(*overrides)
    guard = make_guard(cfg, make_virtual_bench(cfg, np.random.default_rng(seed)))
    procedure = ResetProcedure(cfg.reset, cfg.env.p_min, cfg.n_axes, np.random.default_rng(seed + 100))
    return cfg, guard, procedure


def _place(guard: SafetyGuard, z: list[float]) -> float:
    """Move to μ + z·σ; return the efficiency there."""
    guard.move_to(np.rint(MU + np.array(z) * SIGMA).astype(np.int64))
    return guard.read_power()


def _z_for(power: float) -> float:
    return math.sqrt(2 * math.log(0.92 / power))


def test_case_1_walks_down_to_a_random_target() -> None:
    _, guard, procedure = _setup()
    procedure.episode_index = 1  # not a neutral episode
    power = _place(guard, [0, 0, 0, 0])
    report = procedure.run(guard, goal=0.85, last_power=power)
    assert report.phases[0] == "walk_down" and "neutral" not in report.phases
    assert report.target_power is not None and 0.3 <= report.target_power <= 0.85
    assert report.power >= 0.2


def test_case_2_reverses_the_last_action_then_climbs() -> None:
    _, guard, procedure = _setup()
    procedure.episode_index = 1
    power = _place(guard, [0, 0, 0, _z_for(0.15)])
    assert 0.09 < power < 0.2
    report = procedure.run(guard, goal=0.85, last_power=power, last_action_steps=np.array([0, 0, 0, 500]))
    assert report.phases[:2] == ("reverse", "hill_climb")
    assert report.power >= 0.2
    assert report.target_power is None  # case 1 never ran: the climb ends the reset


def test_case_3_goes_to_neutral_below_the_threshold() -> None:
    _, guard, procedure = _setup()
    procedure.episode_index = 1
    power = _place(guard, [2.5, -2.5, 0, 0])
    assert power < 0.09
    report = procedure.run(guard, goal=0.85, last_power=power)
    assert report.phases[0] == "neutral" and report.neutral_visits >= 1
    assert report.power >= 0.2


@pytest.mark.parametrize("index", [0, 10, 20])
def test_case_3_every_tenth_episode(index: int) -> None:
    _, guard, procedure = _setup()
    procedure.episode_index = index
    power = _place(guard, [0.5, 0, 0, 0])
    assert procedure.run(guard, goal=0.85, last_power=power).phases[0] == "neutral"


@pytest.mark.parametrize(
    "overrides",
    [
        (),
        ("testbed.noise_factor=1",),
        ("testbed.noise_factor=3",),
        ("testbed.noise_factor=1", "testbed.actuator_model=backlash", "testbed.meter_noise_relative=0.01"),
        ("env.p_goal=0.9", "env.p_min=0.4", "env.p_fail=0.2"),
    ],
)
def test_every_reset_ends_at_p_min_within_its_cap(overrides: tuple[str, ...]) -> None:
    cfg, guard, procedure = _setup(*overrides)
    rng = np.random.default_rng(42)
    for i in range(60):
        procedure.episode_index = i
        power = _place(guard, list(rng.uniform(-2.2, 2.2, size=4)))
        last = rng.integers(-6000, 6000, size=4)
        report = procedure.run(guard, goal=cfg.env.p_goal, last_power=power, last_action_steps=last)
        assert report.power >= cfg.env.p_min, report
        assert report.moves <= cfg.reset.max_moves
        # The reported power is the last reading: equal to a fresh one up to the meter's noise (6 σ of two readings).
        noise = cfg.testbed.meter_noise_relative
        assert report.power == pytest.approx(guard.read_power(), rel=9 * noise, abs=1e-12)


def test_no_light_at_neutral_raises_a_clear_error() -> None:
    far = [float(m + 20 * s) for m, s in zip(MU, SIGMA, strict=True)]
    _, guard, procedure = _setup(f"reset.neutral_steps={far}")
    with pytest.raises(ResetError, match="no light around the neutral positions"):
        procedure.run(guard, goal=0.85)


def test_the_move_cap_stops_a_reset() -> None:
    _, guard, procedure = _setup("reset.max_moves=3")
    procedure.episode_index = 1
    power = _place(guard, [0, 0, _z_for(0.1), 0])
    with pytest.raises(ResetError, match=r"reset.max_moves=3 moves"):
        procedure.run(guard, goal=0.85, last_power=power)


def test_method_b_goes_to_neutral_every_episode() -> None:
    _, guard, procedure = _setup("reset.method=neutral")
    for i in range(5):
        procedure.episode_index = i
        power = _place(guard, [0.3, 0, 0, 0])
        assert procedure.run(guard, goal=0.85, last_power=power).phases[0] == "neutral"


def test_method_c_places_uniformly_in_the_box() -> None:
    _, guard, procedure = _setup("reset.method=random_box")
    neutral = np.rint(MU).astype(np.int64)
    offsets = []
    for _ in range(200):
        report = procedure.run(guard, goal=0.85)
        assert report.phases == ("random_box",)
        offsets.append(guard.positions_steps() - neutral)
    offsets = np.array(offsets)
    assert np.all(np.abs(offsets) <= 21000)
    assert offsets.std(axis=0) == pytest.approx(np.full(4, 42000 / math.sqrt(12)), rel=0.15)


NARROW_WINDOW = (
    f"safety.window_min_steps={[float(m - 15000) for m in MU]}",
    f"safety.window_max_steps={[float(m + 15000) for m in MU]}",
)


@pytest.mark.parametrize("seed", range(8))
def test_the_hill_climb_turns_back_at_the_window_edge(seed: int) -> None:
    # Every axis pinned at a corner of the window, P between P_neutral and P_min: an axis whose climb direction
    # points out of the window must turn round instead of standing still until the move cap ends the reset.
    _, guard, procedure = _setup(*NARROW_WINDOW, seed=seed)
    procedure.episode_index = 1
    corner = np.rint(MU + np.array([15000, -15000, 15000, -15000])).astype(np.int64)
    guard.move_to(corner)
    power = guard.read_power()
    assert 0.09 < power < 0.2
    report = procedure.run(guard, goal=0.85, last_power=power, last_action_steps=np.zeros(4, dtype=np.int64))
    assert report.phases[0] == "hill_climb" and report.power >= 0.2
    assert report.moves < 100


@pytest.mark.parametrize("seed", range(4))
def test_resets_keep_to_a_narrow_window(seed: int) -> None:
    lo = [float(m - 15000) for m in MU]
    hi = [float(m + 15000) for m in MU]
    env = make_env(make_cfg(*NARROW_WINDOW))
    env.reset(seed=seed)
    env.action_space.seed(seed)  # the random policy drives the axes into the window's corners
    for _ in range(300):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.all(info["positions_steps"] >= lo) and np.all(info["positions_steps"] <= hi)
        if terminated or truncated:
            _, info = env.reset()
            assert np.all(info["positions_steps"] >= lo) and np.all(info["positions_steps"] <= hi)


def test_every_move_passes_through_the_guard(monkeypatch: pytest.MonkeyPatch) -> None:
    env = make_env(make_cfg("testbed.noise_factor=1"))
    bench_type = type(env.unwrapped.bench)
    counts = {"guard": 0, "bench": 0}
    send, move = SafetyGuard._send, bench_type.move

    def counted_send(self: SafetyGuard, command: np.ndarray):  # type: ignore[no-untyped-def]
        counts["guard"] += 1
        return send(self, command)

    def counted_move(self, steps):  # type: ignore[no-untyped-def]
        counts["bench"] += 1
        return move(self, steps)

    monkeypatch.setattr(SafetyGuard, "_send", counted_send)
    monkeypatch.setattr(bench_type, "move", counted_move)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(100):
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    assert counts["bench"] > 100 and counts["guard"] == counts["bench"]


def test_resets_use_the_previous_episode() -> None:
    env = FiberCouplingEnv()
    env.reset(seed=0)
    _, info = env.reset()  # episode 1 starts from episode 0's state, not from a fresh random draw
    assert info["reset"]["episode_index"] == 1
    assert "neutral" not in info["reset"]["phases"]


def test_the_authors_reset_reproduces_their_start_powers() -> None:
    """SPEC §1.5: a fresh random start every time, the walk down, the climb to P/0.92 ≥ P_min, no final steps.

    Their reset study (r = 24000, method A) measured start powers ≥ 0.184 (P_min = 0.2 times the 0.92 their fit
    leaves out) with medians of 0.211 and 0.213; the neutral visit is a fresh draw within ±r (docs/studies.md).
    """
    _, guard, procedure = _setup("reset.method='authors'", "reset.authors_radius_steps=24000")
    reports = [procedure.run(guard, goal=0.85, last_power=0.5) for _ in range(500)]
    powers = np.array([r.power for r in reports])
    assert powers.min() >= 0.2 * 0.92 and powers.min() < 0.19  # the climb stops just above 0.184
    assert 0.195 <= float(np.median(powers)) <= 0.225
    assert all(r.phases[0] == "random_start" and "final_random" not in r.phases for r in reports)
    # every tenth reset visits neutral before the walk down
    assert all("neutral" in r.phases for r in reports[::10])


class _Recorder:
    """A guard's ``move_to`` targets, recorded as they pass."""

    def __init__(self, guard: SafetyGuard) -> None:
        self.targets: list[np.ndarray] = []
        move_to = guard.move_to

        def recording(target: np.ndarray) -> object:
            self.targets.append(np.asarray(target).copy())
            return move_to(target)

        guard.move_to = recording  # type: ignore[method-assign]


@pytest.mark.parametrize(("reading", "at_neutral"), [("random", False), ("peak", True)])
def test_the_authors_neutral_visit_is_a_fresh_draw_or_the_peak(reading: str, at_neutral: bool) -> None:
    radius = 21000
    _, guard, procedure = _setup(
        "reset.method='authors'",
        f"reset.authors_radius_steps={radius}",
        "reset.neutral_every_episodes=1",
        f"reset.authors_neutral='{reading}'",
    )
    recorder = _Recorder(guard)
    visits = []
    for _ in range(20):
        recorder.targets.clear()
        procedure.run(guard, goal=0.85)
        visits.append(recorder.targets[1])  # the random start, then the neutral visit (then perhaps more)
    offsets = np.abs(np.array(visits) - procedure.neutral_steps)
    assert (offsets <= radius).all()
    assert (offsets == 0).all() == at_neutral


def test_the_authors_reset_stops_after_too_many_draws() -> None:
    # ±1e6 steps around neutral is dark nearly everywhere: the draws never find light.
    _, guard, procedure = _setup(
        "reset.method='authors'", "reset.authors_radius_steps=1000000", "reset.authors_max_draws=3"
    )
    with pytest.raises(ResetError, match=r"3 fresh draws within ±reset.authors_radius_steps=1000000"):
        procedure.run(guard, goal=0.85)


def test_each_authors_draw_restarts_the_move_count() -> None:
    # At the training scripts' ±109 227 a reset needs dozens of draws, hundreds of moves in all (docs/studies.md).
    _, guard, procedure = _setup("reset.method='authors'", "reset.max_moves=60")
    reports = [procedure.run(guard, goal=0.85) for _ in range(5)]
    assert max(r.moves for r in reports) > 60
    assert all(r.power >= 0.2 * 0.92 for r in reports)


def test_the_authors_reset_ignores_the_previous_episode() -> None:
    def starts(last_power: float) -> list[float]:
        _, guard, procedure = _setup("reset.method='authors'", seed=3)
        return [procedure.run(guard, goal=0.85, last_power=last_power).power for _ in range(20)]

    assert starts(0.01) == starts(0.8)


@pytest.mark.parametrize("method", ["authors", "random_box"])
def test_resets_to_absolute_positions_need_the_testbed(method: str) -> None:
    lab = Path(__file__).resolve().parents[3] / "examples" / "lab-emulated.toml"
    with pytest.raises(ConfigError, match=f"reset.method='{method}' needs bench.kind='virtual'"):
        load_config(lab, [f"reset.method='{method}'"])


def test_the_env_runs_the_authors_reset() -> None:
    env = make_env(make_cfg("reset.method='authors'"))
    env.reset(seed=1)
    for _ in range(5):
        env.step(env.action_space.sample())
        _, info = env.reset()
        assert info["reset"]["method"] == "authors" and info["reset"]["phases"][0] == "random_start"
        assert info["power"] >= 0.2 * 0.92
