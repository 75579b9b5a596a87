"""Trained agents: the algorithm registry, training, what a run starts from, evaluation reports, loading a policy.

Training writes checkpoints and resumes from them; :func:`~fibercouple.agents.sources.load_policy` gives a run's
agent or an aligner by name.
"""

from fibercouple.agents.registry import ALGORITHMS, AlgorithmSpec, build_kwargs, get_algorithm, resolved_hyperparameters

__all__ = ["ALGORITHMS", "AlgorithmSpec", "build_kwargs", "get_algorithm", "resolved_hyperparameters"]
