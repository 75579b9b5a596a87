"""What every aligner shares: it acts through the env like an agent, and sees only what an agent could see.

An aligner is told what a table shows — after a reset its ``info`` (settled power, controller counters, goal), after
each move the command that was sent, the counters, the in-motion samples with their times and the settled reading —
and proposes the next move. It never looks at the env or the bench it is given: on a virtual testbed it cannot read
the true positions or the optimum, so what works here works on the table. Its state persists across episodes (it may
learn the table) and round-trips through :meth:`Aligner.state_dict`; its randomness comes from the generator it is
given.

An aligner is a :class:`~fibercouple.episodes.Policy`: the episode loop (:func:`fibercouple.episodes.run_episode`)
calls ``begin_episode(info)`` after each reset, ``act(obs, env)`` for each move, ``observe(info)`` after it.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from fibercouple.aligners.play import PlayTracker
from fibercouple.config import Config
from fibercouple.episodes.policy import Policy
from fibercouple.errors import ConfigError

#: Readings below this are noise, not light: their logarithm would dominate a fit.
DARK = 1e-4


@dataclass(frozen=True)
class MoveSeen:
    """One move as the table showed it.

    :param counters_before: the controller counters before the move (steps).
    :param counters_after: the counters after it (steps).
    :param sent_steps: the command the guard sent (steps).
    :param in_motion: the efficiencies sampled during the move, the reading before it first.
    :param times_s: the time of each sample from the start of the move (s).
    :param settled: the settled reading after the move.
    :param taken_up_steps: the play the move took up first, per axis (steps), when the aligner knows the play
        (``aligner.play_steps``); then ``counters_*`` are the mirrors' positions, not the counters.
    """

    counters_before: NDArray[np.float64]
    counters_after: NDArray[np.float64]
    sent_steps: NDArray[np.float64]
    in_motion: NDArray[np.float64]
    times_s: NDArray[np.float64]
    settled: float
    taken_up_steps: NDArray[np.float64] | None = None

    def sample_positions(self) -> NDArray[np.float64]:
        """Where each in-motion sample was taken, by the fraction of the move's time (counters, steps).

        The mechanism lags the counter by the dead zone at the start of a move; the fraction of the time is the
        best guess an aligner can make without knowing it. With a known play, the mirror stands still while the
        move takes it up, then follows.
        """
        span = float(self.times_s[-1]) if self.times_s.size and self.times_s[-1] > 0 else 1.0
        fractions = np.clip(self.times_s / span, 0.0, 1.0)
        if self.taken_up_steps is None:
            return self.counters_before + np.outer(fractions, self.counters_after - self.counters_before)
        travel = np.abs(self.counters_after - self.counters_before)
        along = np.clip(np.outer(fractions, np.abs(self.sent_steps)) - self.taken_up_steps, 0.0, travel)
        return self.counters_before + np.sign(self.counters_after - self.counters_before) * along


class Aligner(Policy):
    """A training-free policy that couples the light by moving the axes through the env.

    :param cfg: the configuration (``[aligner]``, the env's a_max and goal, the calibrated widths).
    :param rng: the aligner's random source.
    """

    #: The name in the registry and on the command line.
    name: str
    kind = "aligner"

    def __init__(self, cfg: Config, rng: np.random.Generator) -> None:
        """See the class docstring."""
        self.cfg = cfg
        self.rng = rng
        self.a_max = float(cfg.env.max_action_steps)
        width = cfg.aligner.width_steps if cfg.aligner.width_steps is not None else cfg.testbed.width_steps
        self.width_steps = np.asarray(width, dtype=np.float64)
        if self.width_steps.shape != (cfg.n_axes,) or np.any(self.width_steps <= 0):
            raise ConfigError(
                f"aligner.width_steps={list(width)}: expected {cfg.n_axes} positive widths (steps), one per axis"
            )
        self.goal = cfg.env.p_goal
        play = cfg.aligner.play_steps
        # With the mounts' play known, the aligner works in the mirrors' positions and its moves take the play up.
        self.play = None if play is None else PlayTracker(play, cfg.n_axes)
        self.counters = np.zeros(cfg.n_axes)  # the mirrors' positions as the aligner knows them (steps)
        self.power = 0.0
        self.episodes = 0
        self.moves = 0
        self._notes: list[str] = []  # what it changed of its own accord (a dithering it broke), for the log

    @property
    def n_axes(self) -> int:
        """The number of axes."""
        return int(self.width_steps.size)

    # -- the episode loop --------------------------------------------------------------------------------------
    def begin_episode(self, info: dict[str, Any]) -> None:
        """A reset ended: ``info`` holds the settled power, the counters and the goal."""
        self.counters = np.asarray(info["positions_steps"], dtype=np.float64)
        if self.play is not None:
            self.counters = self.play.after_reset(self.counters)
        self.power = float(info["power"])
        self.goal = float(info.get("goal", self.goal))
        self.episodes += 1
        self.start_episode()

    def act(self, obs: NDArray[np.float32], env: gym.Env) -> NDArray[np.float32]:
        """The next move as an action in [-1, 1] (units of a_max); ``obs`` and ``env`` are not looked at."""
        steps = np.asarray(self.propose_steps(), dtype=np.float64)
        if self.play is not None:
            steps = self.play.command_for(steps)
        return np.clip(steps / self.a_max, -1.0, 1.0).astype(np.float32)

    def observe(self, info: dict[str, Any]) -> None:
        """A move ended: learn from what the table showed."""
        after = np.asarray(info["positions_steps"], dtype=np.float64)
        sent = np.asarray(info["sent_steps"], float)
        taken: NDArray[np.float64] | None
        if self.play is not None:
            after, taken = self.play.after_move(after)
        else:
            # A counter that moved less than the command shows steps lost at the move's start (a dead zone the
            # controller saw): the mirror stood still while the motor took them up, then followed.
            lost = np.clip(np.abs(sent) - np.abs(after - self.counters), 0.0, None)
            taken = lost if np.any(lost > 0) else None
        samples = np.asarray(info["in_motion_power"], dtype=np.float64)
        times = np.asarray(info.get("in_motion_times_s", np.linspace(0.0, 1.0, samples.size)), dtype=np.float64)
        move = MoveSeen(self.counters, after, sent, samples, times, info["power"], taken)
        self.counters = after
        self.power = float(info["power"])
        self.moves += 1
        self.learn(move)

    # -- what each aligner decides -------------------------------------------------------------------------------
    def start_episode(self) -> None:
        """Called after each reset (``counters`` and ``power`` are set)."""

    @abstractmethod
    def propose_steps(self) -> NDArray[np.float64]:
        """The next move (steps per axis); the env clips it to a_max and the guard to the window."""

    @abstractmethod
    def learn(self, move: MoveSeen) -> None:
        """What to remember of ``move``."""

    # -- state -------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything learned, plus the random state, as plain data (numpy arrays allowed)."""
        return {
            "name": self.name,
            "episodes": self.episodes,
            "moves": self.moves,
            "rng": self.rng.bit_generator.state,
            # Where the episode in progress stands: a checkpoint taken between two moves goes on from there.
            "counters": self.counters.copy(),
            "power": self.power,
            "goal": self.goal,
            "episode_state": self.episode_state(),
            **({} if self.play is None else {"play": self.play.state_dict()}),
            **self.learned_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict` of an aligner of the same method."""
        if state.get("name") != self.name:
            raise ConfigError(f"the saved aligner state is of {state.get('name')!r}, not of {self.name!r}")
        self.episodes = int(state["episodes"])
        self.moves = int(state["moves"])
        self.rng.bit_generator.state = state["rng"]
        if "counters" in state:  # states saved before the episode's own were kept start at the next reset
            self.counters = np.asarray(state["counters"], dtype=np.float64)
            self.power, self.goal = float(state["power"]), float(state["goal"])
            self.load_episode_state(state["episode_state"])
        if self.play is not None and "play" in state:
            self.play.load_state_dict(state["play"])
        self.load_learned_state(state)

    def check_state(self) -> None:
        """After :meth:`load_state_dict`: that what was loaded can be used (shapes, finite figures).

        :raises ValueError: naming what does not fit.
        """
        n = self.n_axes
        if np.shape(self.counters) != (n,) or not np.all(np.isfinite(self.counters)):
            raise ValueError(f"counters {np.asarray(self.counters).tolist()!r}: expected {n} finite positions")
        if not (np.isfinite(self.power) and np.isfinite(self.goal)):
            raise ValueError(f"power {self.power!r} and goal {self.goal!r}: expected finite numbers")

    def learned_state(self) -> dict[str, Any]:
        """What this aligner learned about the table (none by default)."""
        return {}

    def episode_state(self) -> dict[str, Any]:
        """What it holds of the episode in progress beyond :meth:`learned_state` (none by default)."""
        return {}

    def load_episode_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`episode_state`."""

    def load_learned_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`learned_state`."""

    # -- notes -------------------------------------------------------------------------------------------------
    def note(self, text: str) -> None:
        """Keep ``text`` for the episode's log (``align`` prints it after the move)."""
        self._notes.append(f"move {self.moves}: {text}")

    def take_notes(self) -> list[str]:
        """The notes since the last call, oldest first; they are then forgotten."""
        notes, self._notes = self._notes, []
        return notes

    # -- helpers -----------------------------------------------------------------------------------------------
    def clip_to_a_max(self, steps: NDArray[np.float64]) -> NDArray[np.float64]:
        """``steps`` scaled down (same direction) so that no axis exceeds a_max."""
        largest = float(np.max(np.abs(steps), initial=0.0))
        return steps if largest <= self.a_max else steps * (self.a_max / largest)
