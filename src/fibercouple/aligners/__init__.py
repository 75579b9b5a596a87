"""Training-free aligners: policies that couple the light through the same env, guard and a_max as an agent.

``make_aligner(cfg, rng)`` builds the one ``cfg.aligner.method`` names. Each acts one move per env step, sees only
what a table shows (:mod:`fibercouple.aligners.base`), keeps what it learned across episodes and saves it.
"""

from __future__ import annotations

import numpy as np

from fibercouple.aligners.base import Aligner, MoveSeen
from fibercouple.aligners.blackbox import HillClimbAligner, NelderMeadAligner, RandomAligner, SPSAAligner
from fibercouple.aligners.model import SeparableAligner
from fibercouple.aligners.quadratic import QuadraticAligner
from fibercouple.config import Config
from fibercouple.errors import ConfigError

ALIGNERS: dict[str, type[Aligner]] = {
    cls.name: cls
    for cls in (RandomAligner, HillClimbAligner, SeparableAligner, QuadraticAligner, SPSAAligner, NelderMeadAligner)
}


def make_aligner(cfg: Config, rng: np.random.Generator | None = None, method: str | None = None) -> Aligner:
    """The aligner ``method`` (default ``cfg.aligner.method``), seeded with ``rng`` (default: from ``cfg.seed``).

    It pins numpy's BLAS to one thread for the process: a least-squares fit summed in another order by more threads
    takes another path through a hold or a comparison, so the figures would depend on ``OMP_NUM_THREADS``.
    """
    name = method or cfg.aligner.method
    if name not in ALIGNERS:
        raise ConfigError(f"aligner {name!r} is not one of {', '.join(ALIGNERS)}")
    _one_blas_thread()
    return ALIGNERS[name](cfg, rng if rng is not None else np.random.default_rng(cfg.seed))


def _one_blas_thread() -> None:
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")  # for the rest of the process; the aligners' matrices are small


__all__ = [
    "ALIGNERS",
    "Aligner",
    "HillClimbAligner",
    "MoveSeen",
    "NelderMeadAligner",
    "QuadraticAligner",
    "RandomAligner",
    "SPSAAligner",
    "SeparableAligner",
    "make_aligner",
]
