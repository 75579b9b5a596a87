"""Algorithms, training with checkpoints and resume, evaluation protocols and scripted agents."""

from fibercouple.agents.registry import ALGORITHMS, AlgorithmSpec, build_kwargs, get_algorithm, resolved_hyperparameters

__all__ = ["ALGORITHMS", "AlgorithmSpec", "build_kwargs", "get_algorithm", "resolved_hyperparameters"]
