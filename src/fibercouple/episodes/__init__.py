"""Policies and their episodes: what agents, aligners and the hold command share.

:class:`Policy` (act, with ``begin_episode`` and ``observe`` as hooks) and the scripted policies
(:mod:`~fibercouple.episodes.policy`), one episode or many (:mod:`~fibercouple.episodes.loop`), and the paper's
evaluation protocols (:mod:`~fibercouple.episodes.evaluation`). This layer knows the env, not how a policy was made.
"""

from fibercouple.episodes.loop import EpisodeRecord, run_episode, run_episodes, summarize_episodes
from fibercouple.episodes.policy import SCRIPTED, HoldPolicy, OraclePolicy, Policy, RandomPolicy

__all__ = [
    "SCRIPTED",
    "EpisodeRecord",
    "HoldPolicy",
    "OraclePolicy",
    "Policy",
    "RandomPolicy",
    "run_episode",
    "run_episodes",
    "summarize_episodes",
]
