"""Resets that follow the table (``reset.neutral = "follow"``) and the first-light search."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fibercouple.bench import SafetyGuard, VirtualBench, make_guard, make_virtual_bench
from fibercouple.bench.protocol import MoveResult
from fibercouple.config import Config
from fibercouple.env import ResetError, ResetProcedure, make_env
from fibercouple.env.fiber_env import fiber_env
from fibercouple.env.first_light import SearchGrid
from fibercouple.errors import ConfigError
from tests.conftest import make_cfg

MU = np.array(Config().testbed.centre_steps)
SIGMA = np.array(Config().testbed.width_steps)


class _RecordingBench:
    """A virtual bench that records every command and the counters after it."""

    def __init__(self, bench: VirtualBench) -> None:
        self.inner = bench
        self.commands: list[np.ndarray] = []
        self.counters: list[np.ndarray] = []

    def __getattr__(self, name: str) -> object:
        return getattr(self.inner, name)

    @property
    def axis_names(self) -> tuple[str, ...]:
        return self.inner.axis_names

    def move(self, steps: np.ndarray) -> MoveResult:
        result = self.inner.move(steps)
        self.commands.append(np.asarray(steps).copy())
        self.counters.append(result.positions_steps.copy())
        return result


def _procedure(cfg: Config, follow: bool, seed: int = 0) -> ResetProcedure:
    return ResetProcedure(cfg.reset, cfg.env.p_min, cfg.n_axes, np.random.default_rng(seed), follow=follow)


def _lost_table(*overrides: str, offset_sigma: float = 3.0) -> tuple[Config, _RecordingBench, SafetyGuard]:
    """A testbed whose optimum moved ``offset_sigma`` σ on every axis: no light at neutral."""
    cfg = make_cfg("reset.neutral_search_moves=0", *overrides)
    bench = _RecordingBench(make_virtual_bench(cfg, np.random.default_rng(1)))
    bench.inner.misalign(offset_sigma * SIGMA * np.array([1, -1, 1, -1]))
    return cfg, bench, make_guard(cfg, bench)  # type: ignore[arg-type]


def test_auto_follows_on_the_table_and_on_a_drifting_testbed_only() -> None:
    assert make_cfg().neutral_mode() == "fixed"
    assert make_cfg("testbed.step_loss_fraction=0.02").neutral_mode() == "follow"
    assert make_cfg("testbed.drift_steps_per_s=[0.1, 0, 0, 0]").neutral_mode() == "follow"
    assert make_cfg("testbed.drift_random_walk_steps=[1, 1, 1, 1]").neutral_mode() == "follow"
    assert make_cfg("testbed.step_loss_fraction=0.02", "reset.neutral='fixed'").neutral_mode() == "fixed"
    assert make_cfg("reset.neutral='follow'").neutral_mode() == "follow"
    with pytest.raises(ConfigError, match=r"reset\.neutral"):
        make_cfg("reset.neutral='moving'")


def test_follow_moves_neutral_to_the_median_of_the_last_goal_states() -> None:
    cfg = make_cfg("reset.follow_goals=3")
    procedure = _procedure(cfg, follow=True)
    base = np.rint(MU).astype(np.int64)
    assert np.array_equal(procedure.neutral_steps, base)
    for shift in ([100, 0, 0, 0], [300, 10, 0, 0], [200, 20, 0, -50], [1000, 30, 0, -70]):
        procedure.note_goal(base + shift)
    # The last three: medians of (300, 200, 1000), (10, 20, 30), (0, 0, 0), (0, -50, -70).
    assert np.array_equal(procedure.neutral_steps, base + [300, 20, 0, -50])
    fixed = _procedure(cfg, follow=False)
    fixed.note_goal(base + 5000)
    assert np.array_equal(fixed.neutral_steps, base)


def test_follow_survives_a_checkpoint_and_a_fresh_sequence_forgets() -> None:
    cfg = make_cfg("reset.neutral='follow'")
    procedure = _procedure(cfg, follow=True)
    procedure.note_goal(np.rint(MU).astype(np.int64) + 777)
    state = procedure.state_dict()
    resumed = _procedure(cfg, follow=True, seed=9)
    resumed.load_state_dict(state)
    assert np.array_equal(resumed.neutral_steps, procedure.neutral_steps)
    legacy = {k: v for k, v in state.items() if k != "goal_positions_steps"}
    resumed.load_state_dict(legacy)  # a checkpoint of an older version
    assert np.array_equal(resumed.neutral_steps, np.rint(MU).astype(np.int64))
    procedure.restart(np.random.default_rng(0))
    assert np.array_equal(procedure.neutral_steps, np.rint(MU).astype(np.int64))


def test_the_env_notes_its_goal_states_and_its_checkpoint_keeps_them() -> None:
    from fibercouple.episodes import OraclePolicy

    cfg = make_cfg("reset.neutral='follow'", "testbed.drift_steps_per_s=[20, 0, 0, 0]")
    env = make_env(cfg)
    obs, _ = env.reset(seed=0)
    agent = OraclePolicy()
    terminated = False
    while not terminated:
        obs, _, terminated, truncated, info = env.step(agent.act(obs, env))
        assert not truncated
    assert info["outcome"] == "goal"
    inner = fiber_env(env)
    assert np.array_equal(inner.resetter.neutral_steps, info["positions_steps"])
    twin = fiber_env(make_env(cfg))
    twin.set_state(inner.get_state())
    assert np.array_equal(twin.resetter.neutral_steps, info["positions_steps"])


def test_the_grid_walks_shells_outwards_inside_the_window() -> None:
    centre = np.zeros(4, dtype=np.int64)
    grid = SearchGrid(centre, 10, 30, np.full(4, -1000), np.full(4, 1000))
    assert grid.shells == 3
    assert [len(grid.shell(k)) for k in (1, 2, 3)] == [3**4 - 1, 5**4 - 3**4, 7**4 - 5**4]
    points = np.array(list(grid.points()))
    assert len(points) == grid.size() == 7**4 - 1
    rings = np.abs(points).max(axis=1) // 10
    assert np.all(np.diff(rings) >= 0)  # never back to an inner shell
    assert len({tuple(p) for p in points}) == len(points)
    # Inside a shell each point is the nearest left to the previous one: most steps are one grid spacing.
    steps = np.abs(np.diff(points, axis=0)).max(axis=1)
    assert np.median(steps) == 10
    narrow = SearchGrid(centre, 10, 30, np.array([-15, -1000, -1000, -1000]), np.full(4, 1000))
    assert np.all(np.array(list(narrow.points()))[:, 0] >= -15)


def test_the_first_light_search_finds_light_where_neutral_has_none() -> None:
    cfg, bench, guard = _lost_table()
    assert guard.read_power() < 0.01
    procedure = _procedure(cfg, follow=True)
    report = procedure.run(guard, goal=0.85)
    assert "first_light" in report.phases and "climb" in report.phases
    assert report.power >= cfg.env.p_min
    lo, hi = guard.window_min_steps, guard.window_max_steps
    for command, counters in zip(bench.commands, bench.counters, strict=True):
        assert np.all(np.abs(command) <= cfg.safety.max_reset_step_steps)
        assert np.all((counters >= lo) & (counters <= hi))
    # Where light was found is the new neutral: the next visit to neutral has light at once.
    assert not np.array_equal(procedure.neutral_steps, np.rint(MU).astype(np.int64))
    procedure.episode_index = 10
    again = procedure.run(guard, goal=0.85, last_power=guard.read_power())
    assert "first_light" not in again.phases


def test_the_search_never_leaves_a_narrow_window() -> None:
    lo = [float(m - 45_000) for m in MU]
    hi = [float(m + 25_000) for m in MU]
    cfg, bench, guard = _lost_table(f"safety.window_min_steps={lo}", f"safety.window_max_steps={hi}")
    report = _procedure(cfg, follow=False).run(guard, goal=0.85)
    assert report.power >= cfg.env.p_min
    counters = np.array(bench.counters)
    assert np.all(counters >= np.array(lo)) and np.all(counters <= np.array(hi))


def test_with_the_laser_off_the_whole_search_runs_then_the_reset_says_what_it_searched() -> None:
    cfg, bench, guard = _lost_table("reset.search_radius_steps=40000", offset_sigma=0.0)
    bench.inner.coupling = dataclasses.replace(bench.inner.coupling, amplitude=1e-9)  # the laser is off
    with pytest.raises(ResetError) as caught:
        _procedure(cfg, follow=True).run(guard, goal=0.85)
    message = str(caught.value)
    assert "624 points of a grid of 20000 steps out to ±40000 steps per axis" in message
    assert "reset.search_threshold=0.01" in message and "Check the laser" in message
    # One move to neutral (in one chunk), then one move per grid point at most one spacing apart (two chunks each).
    assert len(bench.commands) >= 624 + 1


def test_without_the_search_the_reset_fails_as_before() -> None:
    cfg, bench, guard = _lost_table("reset.search_radius_steps=0")
    with pytest.raises(ResetError, match=r"no first-light search \(reset.search_radius_steps=0\)"):
        _procedure(cfg, follow=True).run(guard, goal=0.85)
    assert len(bench.commands) == 1  # the move to neutral, nothing more


def test_find_light_on_its_own_does_not_move_when_there_is_light() -> None:
    cfg = make_cfg()
    bench = _RecordingBench(make_virtual_bench(cfg, np.random.default_rng(0)))
    guard = make_guard(cfg, bench)  # type: ignore[arg-type]
    report = _procedure(cfg, follow=False).find_light(guard)
    assert report.moves == 0 and bench.commands == []
    cfg, bench, guard = _lost_table()
    report = _procedure(cfg, follow=False).find_light(guard)
    assert report.power >= cfg.reset.neutral_below_power and report.moves == len(bench.commands) > 0


def test_search_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match=r"reset.search_radius_steps=5000 is below reset.search_spacing_steps=20000"):
        make_cfg("reset.search_radius_steps=5000")


def test_find_light_tries_neutral_first_and_reports_what_it_read_there() -> None:
    # The mirrors were moved off (P ~0.13, light but dim) while neutral is still the peak: neutral is the answer.
    cfg = make_cfg()
    bench = _RecordingBench(make_virtual_bench(cfg, np.random.default_rng(0)))
    guard = make_guard(cfg, bench)  # type: ignore[arg-type]
    guard.move_to(np.rint(np.array(cfg.reset.neutral_steps) + 2.0 * SIGMA * np.array([1, 0, 0, 0])).astype(np.int64))
    assert 0.09 < guard.read_power() < 0.2
    moved = len(bench.commands)
    lines: list[str] = []
    report = _procedure(cfg, follow=False).find_light(guard, echo=lines.append)
    assert report.centre_power is not None and report.centre_power > 0.9  # neutral read first
    assert report.power == report.centre_power and report.phases == ("neutral",)  # back, and no search
    assert len(bench.commands) == 2 * moved  # the way back in as many guarded chunks as the way out
    assert lines[0].startswith("  centre: P 0.9")
    # With no light at neutral, what the search found is reported beside the centre's reading.
    cfg, bench, guard = _lost_table()
    report = _procedure(cfg, follow=False).find_light(guard)
    assert report.centre_power is not None and report.centre_power < cfg.reset.search_threshold < report.power


@pytest.mark.parametrize(("axes", "shells", "edge"), [(2, 3, 1), (4, 2, 0), (4, 3, 2), (3, 2, 5)])
def test_the_search_counts_its_points_as_it_walks_them_inside_the_window(axes: int, shells: int, edge: int) -> None:
    centre = np.full(axes, 100_000, dtype=np.int64)
    spacing = 1000
    high = centre + edge * spacing + 500  # the window cuts the square on the high side of every axis
    grid = SearchGrid(centre, spacing, shells * spacing, centre - 10 * spacing, high)
    walked = np.array(list(grid.points()))
    assert grid.size() == len(walked) == len({tuple(p) for p in walked})
    assert np.all(walked <= high) and not any(np.array_equal(p, centre) for p in walked)
    assert grid.size() == (2 * shells + 1) ** axes - 1 if edge >= shells else grid.size() < (2 * shells + 1) ** axes


def test_six_axes_search_their_first_shell_at_once_and_build_the_next_only_when_they_reach_it() -> None:
    centre = np.full(6, 5_000_000, dtype=np.int64)
    grid = SearchGrid(centre, 6000, 18_000, centre - 10**6, centre + 10**6)
    assert grid.size() == 7**6 - 1  # 117 648 points out to three spacings, counted without building them
    first = [p for _, p in zip(range(3**6 - 1), grid.points(), strict=False)]
    assert len(first) == 728 and all(np.abs(p - centre).max() == 6000 for p in first)
    assert set(grid._built) == {1}  # the 14 896 points of the second shell wait until the search needs them
