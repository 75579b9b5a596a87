"""The fiber-coupling environment of the paper, on any bench."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from fibercouple import ENV_ID, LAB_ENV_ID
from fibercouple.bench.factory import EventSink, make_bench, make_guard
from fibercouple.bench.protocol import Bench, Restartable
from fibercouple.bench.safety import SafetyGuard
from fibercouple.config import Config
from fibercouple.env.resets import ResetProcedure, ResetReport
from fibercouple.env.reward import reward, run_max_return
from fibercouple.errors import BenchError

#: Declared range of every efficiency in the observation.
POWER_BOUNDS = (-1.0, 2.0)


def round_half_away(x: NDArray[np.float64]) -> NDArray[np.int64]:
    """Round to the nearest integer, halves away from zero (``np.around`` rounds halves to even: SPEC §5.9)."""
    return (np.sign(x) * np.floor(np.abs(x) + 0.5)).astype(np.int64)


class FiberCouplingEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Couple a laser beam into a single-mode fiber by steering motorised mirror axes.

    ## Description
    The paper's environment (Richtmann, Schmiesing et al., TMLR 2025, §3). An agent moves k mirror axes (four in
    the paper: tilt x and y of two mirrors) by relative steps of open-loop stepper actuators and observes only the
    coupling efficiency P (fiber power over input power, 0 to 1): before, during and after each move. It must
    raise P above P_goal as fast as possible without dropping below P_fail. The env drives a
    :class:`~fibercouple.bench.protocol.Bench` — the virtual testbed or the real table — always through a
    :class:`~fibercouple.bench.safety.SafetyGuard`.

    ## Action Space
    ``Box(-1, 1, (k,), float32)``. Action i moves axis i by ``round(a_i · a_max)`` steps (halves away from zero),
    clipped by the guard to its maximum step and travel window. All axes move at once.

    | Num | Action | Unit | Min | Max |
    |-----|--------|------|-----|-----|
    | i = 0…k−1 | relative move of axis i (m1x, m1y, m2x, m2y) | a_max steps | -1 | 1 |

    ## Observation Space
    ``Box((1 + b·n [+ k] [+ B],), float32)`` with history n and block size b = k + 1 + [1] + [2]:
    ``[P_{t−n}, (a_j, P_ave,j, P_max,j, x_max,j, P_j) for j = t−n+1 … t] [+ positions] [+ trace]``, oldest first
    (SPEC §1.2).
    P_ave, P_max and x_max come from the m in-motion samples of move j (both ends included); x_max is the argmax
    index divided by m − 1, so 0 means the start of the move and 1 its end (the authors' code; the paper writes
    m + 1). ``a_j`` is the command actually sent, in units of a_max. After a reset the history holds P_0 and
    no-moves: ``[P_0] + n·[0…0, P_0, P_0, 0, P_0]``.

    | Num | Observation | Unit | Min | Max | History |
    |-----|-------------|------|-----|-----|---------|
    | 0 | P_{t−n}, efficiency before the oldest move | efficiency | -1 | 2 | oldest |
    | 1+b·j+i | a_i of move j (i < k) | a_max | -1 | 1 | j = 0…n−1 |
    | 1+b·j+k | P_ave of move j (``obs_power_average``) | efficiency | -1 | 2 | j = 0…n−1 |
    | next two | P_max, x_max of move j (``obs_power_max``) | efficiency, fraction | -1 / 0 | 2 / 1 | j |
    | 1+b·j+b−1 | P after move j | efficiency | -1 | 2 | j = 0…n−1 |
    | next k | (x_i − neutral_i) / position_scale_steps (``obs_positions``) | scaled steps | window | window | now |
    | last B | a cavity's trace now, one FSR in B bins over its peaks' sum (``obs_trace_bins``) | share | -1 | 2 | now |

    Efficiencies are not clipped: a reading on a miscalibrated table may leave [0, 1] (the declared bounds are
    wider). Positions are bounded by the safety window.

    ## Rewards
    The paper's §3 with Table 2 (``fibercouple.env.reward.reward``), t the 1-based step and T the episode limit:
    goal (P_t > P_goal) ``A_g((1−α_g)e^{−β_g1 t/T} + α_g e^{β_g2 P_t/P_goal})``; fail (P_t < P_fail)
    ``−A_f((1−α_f)e^{−β_f1 t/T} + α_f e^{−β_f2 P_t/P_fail})``; otherwise
    ``A_s/T((1−α_s)e^{β_s(P_t−P_goal)} + α_s(P_t − P_min))``. :meth:`max_return` gives the normaliser.

    ## Starting State
    The reset procedure of ``reset.method`` (``fibercouple.env.resets``); the paper's ends with P_0 ≥ P_min.
    ``reset(seed=s)`` also restarts a virtual bench (start positions, clock, actuator state), so a seed reproduces
    a whole sequence of episodes. Statistics of the reset are in ``info["reset"]``. ``options={"measure_power":
    True}`` makes the reset read the power afresh instead of using the last step's (after a misalignment);
    ``options={"start_here": True}`` starts the episode where the bench is, without the reset procedure (to re-couple
    from the present state, as ``fibercouple guard`` does).

    ## Episode End
    - Termination: P_t > P_goal (goal) or P_t < P_fail (fail).
    - Truncation: after T = ``env.max_episode_steps`` steps, by ``gymnasium.wrappers.TimeLimit`` — the only place
      truncation is issued; the env itself always returns ``truncated=False``. :func:`make_env` adds it.

    ## Arguments
    | Parameter | Type | Default | Description |
    |-----------|------|---------|-------------|
    | config | ``fibercouple.config.Config`` | paper defaults | every setting (``docs/config.md``) |
    | bench | ``Bench`` | virtual testbed of ``config.testbed`` | the bench to drive; wrapped in a guard |
    | on_event | ``(kind, sentence) -> None`` | None | receives the table's pauses, retries and stops |
    | env.p_min / p_fail / p_goal | float | 0.2 / 0.05 / 0.85 | thresholds (Table 1) |
    | env.max_action_steps | int | 6000 | a_max (steps) |
    | env.max_episode_steps | int | 30 | T |
    | env.history_length | int | 4 | n |
    | env.obs_power_average, env.obs_power_max, env.obs_positions | bool | True, True, False | observation parts |
    | env.obs_trace_bins | int | 0 | B: a cavity's trace (0: none) |
    | reward.* | float | Table 2 | reward constants |

    ## Version History
    - v0: the paper's environment, with the authors' code bugs fixed (SPEC §5): real in-motion samples, a settled
      reading after each move, a reset that uses the previous episode, every move through the safety guard.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's own declaration

    def __init__(
        self, config: Config | None = None, bench: Bench | None = None, on_event: EventSink | None = None
    ) -> None:
        """Drive ``bench`` (default: the one ``config.bench`` describes, reporting its events to ``on_event``)."""
        super().__init__()
        self.config = cfg = config if config is not None else Config()
        e = cfg.env
        self.n_axes = cfg.n_axes
        self.a_max = e.max_action_steps
        self.horizon = e.max_episode_steps
        self.p_fail, self.p_min = e.p_fail, e.p_min
        self._goal = e.p_goal
        self._pending_goal: float | None = None
        self._sample_rng_seeded = False
        inner = bench if bench is not None else make_bench(cfg, on_event=on_event)
        self.guard: SafetyGuard = inner if isinstance(inner, SafetyGuard) else make_guard(cfg, inner)
        self.bench = self.guard.bench
        self.resetter = ResetProcedure(
            cfg.reset, e.p_min, self.n_axes, np.random.default_rng(0), follow=cfg.neutral_mode() == "follow"
        )
        self._neutral = np.asarray(cfg.reset.neutral_steps, dtype=np.float64)
        # Domain randomisation: the (virtual) bench draws a testbed for every episode.
        self._varied: Restartable | None = (
            self.bench if isinstance(self.bench, Restartable) and self.bench.varies else None
        )
        self._draw: dict[str, Any] | None = None

        # Observation layout: leading P, n blocks of (action, [P_ave], [P_max, x_max], P), [positions], [trace].
        k, n = self.n_axes, e.history_length
        self._block = k + 1 + int(e.obs_power_average) + 2 * int(e.obs_power_max)
        self._history_size = 1 + self._block * n
        observation_space, action_space = spaces_of(cfg)
        self.observation_space, self.action_space = observation_space, action_space  # type: ignore[assignment]
        size = observation_space.shape[0]

        self._obs = np.zeros(size, dtype=np.float32)
        self._step = 0
        self._power = 0.0
        self._last_command: NDArray[np.int64] | None = None
        self._done = True
        self._episode_return = 0.0

    # -- goal --------------------------------------------------------------------------------------------------
    @property
    def goal(self) -> float:
        """P_goal in effect (a goal schedule changes it between episodes)."""
        return self._goal

    def set_goal(self, p_goal: float, at_next_reset: bool = False) -> None:
        """Change P_goal, now (next step's reward and termination) or from the next reset on.

        A goal schedule uses ``at_next_reset=True`` so that an episode never changes its goal half way.
        """
        lowest = self.p_min + self.config.reset.target_margin
        if not lowest < p_goal <= 1.0:
            raise ValueError(f"goal={p_goal!r}: expected a value in ({lowest:g}, 1] (above P_min + target margin)")
        if at_next_reset:
            self._pending_goal = float(p_goal)
        else:
            self._goal = float(p_goal)
            self._pending_goal = None

    # -- state (checkpoints) -------------------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue exactly where the env is, including the bench (if it is a simulation)."""
        return {
            "obs": self._obs.copy(),
            "step": self._step,
            "power": self._power,
            "last_command": None if self._last_command is None else self._last_command.copy(),
            "done": self._done,
            "episode_return": self._episode_return,
            "goal": self._goal,
            "pending_goal": self._pending_goal,
            "np_random": self.np_random.bit_generator.state,
            "sample_rng_seeded": self._sample_rng_seeded,
            "resetter": self.resetter.state_dict(),
            "bench": self.bench.state_dict() if isinstance(self.bench, Restartable) else None,
            "guard": {"clipped_axes_total": self.guard.clipped_axes_total, "refused_total": self.guard.refused_total},
            "draw": self._draw,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`get_state` (a checkpoint)."""
        if state["obs"].shape != self._obs.shape:
            raise ValueError(f"saved observation has shape {state['obs'].shape}, this env has {self._obs.shape}")
        self._obs[:] = state["obs"]
        self._step = int(state["step"])
        self._power = float(state["power"])
        self._last_command = state["last_command"]
        self._done = bool(state["done"])
        self._episode_return = float(state["episode_return"])
        self._goal = float(state["goal"])
        self._pending_goal = state["pending_goal"]
        self.np_random.bit_generator.state = state["np_random"]
        self._sample_rng_seeded = bool(state["sample_rng_seeded"])
        self.resetter.load_state_dict(state["resetter"])
        if state["bench"] is not None and isinstance(self.bench, Restartable):
            bench_state = dict(state["bench"])
            old = state.get("randomize")  # a checkpoint from when the env held the testbed's draws
            if old is not None:
                bench_state["variation"] = old
            self.bench.load_state_dict(bench_state)
        self._draw = state.get("draw")
        if self._draw is None and state.get("randomize") and state["randomize"]["draw"] is not None:
            self._draw = state["randomize"]["draw"].as_info()
        self.guard.clipped_axes_total = int(state["guard"]["clipped_axes_total"])
        self.guard.refused_total = int(state["guard"]["refused_total"])

    def max_return(self, goal: float | None = None) -> float:
        """The paper's normaliser at ``goal`` (default: the goal in effect); see :func:`.reward.run_max_return`."""
        return run_max_return(self.config, self._goal if goal is None else goal)

    # -- gymnasium API -----------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Run the reset procedure and return the first observation; ``seed`` also restarts a virtual bench."""
        self._check_time_limit()
        super().reset(seed=seed)
        if seed is not None or not self._sample_rng_seeded:
            # One seed drives every random source: the bench's noise and the reset procedure each get a child.
            bench_seed, reset_seed = self.np_random.integers(0, 2**63 - 1, size=2)
            if isinstance(self.bench, Restartable):
                self.bench.restart(np.random.default_rng(int(bench_seed)))
            self.resetter.restart(np.random.default_rng(int(reset_seed)))
            if self._varied is not None:
                self._varied.seed_variation(np.random.default_rng(int(self.np_random.integers(0, 2**63 - 1))))
            self._sample_rng_seeded = True
            self._power = self.guard.read_power()
            self._last_command = None
        if options and options.get("measure_power"):
            # The bench changed behind the env's back (misalignment, a hand on a mirror): read it afresh.
            self._power = self.guard.read_power()
        if self._pending_goal is not None:
            self._goal, self._pending_goal = self._pending_goal, None
        if options and options.get("start_here"):
            report = self._no_reset()
        else:
            if self._varied is not None:
                self._draw = self._varied.new_episode()
                self._power = self.guard.read_power()  # the same mirrors on another testbed
            report = self.resetter.run(self.guard, self._goal, self._power, self._last_command)
        _checked_powers(np.array([report.power]), "the power after the reset")
        self._power = p0 = report.power
        self._step = 0
        self._done = False
        self._episode_return = 0.0
        self._last_command = None

        obs = self._obs
        obs[:] = self.first_observation(p0)
        self._write_positions()
        info = {
            "reset": report.as_info(),
            "power": p0,
            "positions_steps": self.guard.positions_steps(),
            "goal": self._goal,
            "time_s": self.guard.time_s(),
        }
        if self._draw is not None:
            info["testbed"] = self._draw
        return obs.copy(), info

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        """Move the axes by ``action`` · a_max steps (through the guard) and score the settled reading."""
        if self._done:
            if self._step >= self.horizon and self._power >= self.p_fail and self._power <= self._goal:
                raise RuntimeError(
                    f"the episode ran past env.max_episode_steps={self.horizon}, the T of the reward: the env lacks "
                    "a matching TimeLimit; build it with fibercouple.env.make_env(config) or pass "
                    f"max_episode_steps={self.horizon} to gymnasium.make"
                )
            raise RuntimeError("the episode has ended: call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.n_axes,):
            raise ValueError(f"action has shape {a.shape}, expected ({self.n_axes},) (one value per axis)")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action {a.tolist()} contains NaN or infinity; nothing was moved")
        steps = round_half_away(np.clip(a, -1.0, 1.0) * self.a_max)
        move = self.guard.move_agent(steps)
        result = move.result
        samples = _checked_powers(result.in_motion, "an in-motion reading")
        power = float(_checked_powers(np.array([result.settled]), "the settled reading")[0])
        self._step += 1
        r = reward(power, self._step, self.horizon, self.p_fail, self._goal, self.p_min, self.config.reward)
        self._episode_return += r

        peak = int(samples.argmax())
        x_max = peak / (samples.size - 1) if samples.size > 1 else 0.0
        block = self.observation_block(move.sent_steps, float(samples.mean()), float(samples[peak]), x_max, power)
        self._obs[:] = self.shifted_observation(self._obs, block)
        self._write_positions()

        outcome = "goal" if power > self._goal else "fail" if power < self.p_fail else None
        terminated = outcome is not None
        self._done = terminated or self._step >= self.horizon
        self._power = power
        self._last_command = move.sent_steps
        if outcome == "goal":
            self.resetter.note_goal(result.positions_steps)
        info = {
            "episode_step": self._step,
            "power": power,
            "positions_steps": result.positions_steps,
            "in_motion_power": samples,
            "in_motion_times_s": result.sample_times_s,
            "sent_steps": move.sent_steps,
            "clipped_axes": move.clipped_axes,
            "clipped_axes_total": self.guard.clipped_axes_total,
            "goal": self._goal,
            "outcome": outcome,
            "move_duration_s": result.duration_s,
            "time_s": self.guard.time_s(),
        }
        # Truncation belongs to TimeLimit, the only place it is issued.
        return self._obs.copy(), r, terminated, False, info

    # -- the observation, piece by piece (also used to rebuild observations from a step log) ---------------------
    def first_observation(self, p0: float) -> NDArray[np.float32]:
        """The observation after a reset to power ``p0``: ``[P_0] + n·[0…0, P_0, P_0, 0, P_0]`` (positions zero)."""
        obs = np.zeros(self._obs.shape, dtype=np.float32)
        obs[0] = p0
        no_move = np.zeros(self._block, dtype=np.float32)
        k = self.n_axes
        no_move[k:] = p0  # P_ave = P_max = P = P_0
        if self.config.env.obs_power_max:
            no_move[k + int(self.config.env.obs_power_average) + 1] = 0.0  # x_max
        for j in range(self.config.env.history_length):
            obs[1 + j * self._block : 1 + (j + 1) * self._block] = no_move
        return obs

    def observation_block(
        self,
        sent_steps: NDArray[np.int64] | NDArray[np.float64],
        p_ave: float,
        p_max: float,
        x_max: float,
        power: float,
    ) -> NDArray[np.float32]:
        """One move's block of the history: the command in units of a_max, [P_ave], [P_max, x_max], P."""
        e = self.config.env
        k = self.n_axes
        block = np.empty(self._block, dtype=np.float32)
        block[:k] = np.asarray(sent_steps) / self.a_max
        i = k
        if e.obs_power_average:
            block[i] = p_ave
            i += 1
        if e.obs_power_max:
            block[i], block[i + 1] = p_max, x_max
            i += 2
        block[i] = power
        return block

    def shifted_observation(self, obs: NDArray[np.float32], block: NDArray[np.float32]) -> NDArray[np.float32]:
        """``obs`` with its oldest move dropped and ``block`` appended (the positions part unchanged)."""
        out = np.array(obs, dtype=np.float32, copy=True)
        h = self._history_size
        out[: h - self._block] = obs[self._block : h]
        out[h - self._block : h] = block
        return out

    def close(self) -> None:
        """Close the guard and the bench."""
        self.guard.close()

    # -- helpers -----------------------------------------------------------------------------------------------
    def _no_reset(self) -> ResetReport:
        """An episode that starts where the bench is: one fresh reading, nothing moved."""
        power = self.guard.read_power()
        return ResetReport(
            method="none",
            phases=(),
            moves=0,
            neutral_visits=0,
            start_power=power,
            power=power,
            target_power=None,
            duration_s=0.0,
            episode_index=self.resetter.episode_index,
        )

    def _write_positions(self) -> None:
        e = self.config.env
        if e.obs_positions:
            positions = self.guard.positions_steps()
            end = self._history_size + self.n_axes
            self._obs[self._history_size : end] = (positions - self._neutral) / e.position_scale_steps
        if e.obs_trace_bins:
            # The cavity's trace where the axes are now: a fresh one on the testbed, the last reading's on the table.
            trace = self.guard.bench.trace_observation(e.obs_trace_bins)  # type: ignore[attr-defined]
            self._obs[-e.obs_trace_bins :] = np.clip(trace, POWER_BOUNDS[0], POWER_BOUNDS[1])

    def _check_time_limit(self) -> None:
        limit = self.spec.max_episode_steps if self.spec is not None else None
        if limit is not None and limit != self.horizon:
            raise ValueError(
                f"the TimeLimit of {limit} steps differs from env.max_episode_steps={self.horizon}, which the reward "
                "uses as T: build the env with fibercouple.env.make_env(config), or pass "
                f"max_episode_steps={self.horizon} to gymnasium.make"
            )


def _checked_powers(values: NDArray[np.float64], what: str) -> NDArray[np.float64]:
    """``values`` if every one is an efficiency the observation can hold; otherwise a :class:`BenchError`.

    The table's meters are checked where they are read; this is the last line before the reward, the observation
    and the replay buffer, for any bench.
    """
    values = np.asarray(values, dtype=np.float64)
    bad = ~np.isfinite(values) | (values < POWER_BOUNDS[0]) | (values > POWER_BOUNDS[1])
    if np.any(bad):
        raise BenchError(
            f"the bench returned {what} of {values[bad][0]!r}, not an efficiency in [{POWER_BOUNDS[0]:g}, "
            f"{POWER_BOUNDS[1]:g}] (a broken meter or calibration?); the step was not used"
        )
    return values


#: The settings that shape an observation: what a run's data or weights fit, besides the number of axes.
OBSERVATION_KEYS = (
    "history_length",
    "obs_power_average",
    "obs_power_max",
    "obs_positions",
    "obs_trace_bins",
    "max_action_steps",
)


def spaces_of(cfg: Config) -> tuple[spaces.Box, spaces.Box]:
    """The observation and action spaces of an env of ``cfg`` (see the class docstring), without building one."""
    e, k = cfg.env, cfg.n_axes
    n = e.history_length
    block = k + 1 + int(e.obs_power_average) + 2 * int(e.obs_power_max)
    history_size = 1 + block * n
    size = history_size + (k if e.obs_positions else 0) + e.obs_trace_bins
    # Efficiencies get generous bounds: a reading outside [-1, 2] would mean a broken meter or calibration.
    low = np.full(size, POWER_BOUNDS[0], dtype=np.float32)
    high = np.full(size, POWER_BOUNDS[1], dtype=np.float32)
    for j in range(n):
        start = 1 + j * block
        low[start : start + k], high[start : start + k] = -1.0, 1.0
        if e.obs_power_max:
            x_max_index = start + k + int(e.obs_power_average) + 1
            low[x_max_index], high[x_max_index] = 0.0, 1.0
    if e.obs_positions:
        neutral = np.asarray(cfg.reset.neutral_steps, dtype=np.float64)
        window_lo, window_hi = cfg.window_steps()
        low[history_size : history_size + k] = (np.asarray(window_lo) - neutral) / e.position_scale_steps
        high[history_size : history_size + k] = (np.asarray(window_hi) - neutral) / e.position_scale_steps
    return spaces.Box(low, high, dtype=np.float32), spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)


def layout_difference(mine: Config, theirs: Config) -> str | None:
    """The first setting in which two configurations' observations differ, as a sentence part; None if they agree.

    The shape alone does not tell: ``obs_power_average = false`` with ``obs_positions = true`` gives as many
    numbers as the paper's layout, in another meaning.
    """
    if tuple(mine.testbed.axis_names) != tuple(theirs.testbed.axis_names):
        return f"testbed.axis_names={list(theirs.testbed.axis_names)!r}, this one {list(mine.testbed.axis_names)!r}"
    for key in OBSERVATION_KEYS:
        a, b = getattr(mine.env, key), getattr(theirs.env, key)
        if a != b:
            return f"env.{key}={b!r}, this one {a!r}"
    return None


def fiber_env(env: gym.Env) -> FiberCouplingEnv:
    """The :class:`FiberCouplingEnv` inside ``env``'s wrappers."""
    inner = env.unwrapped
    if not isinstance(inner, FiberCouplingEnv):
        raise TypeError(f"expected a FiberCouplingEnv inside the wrappers, found {type(inner).__name__}")
    return inner


def make_env(config: Config | None = None, bench: Bench | None = None, **kwargs: Any) -> gym.Env:
    """The registered env with a TimeLimit of ``config.env.max_episode_steps``."""
    cfg = config if config is not None else Config()
    env_id = LAB_ENV_ID if cfg.bench.kind == "lab" else ENV_ID
    return gym.make(env_id, config=cfg, bench=bench, max_episode_steps=cfg.env.max_episode_steps, **kwargs)
