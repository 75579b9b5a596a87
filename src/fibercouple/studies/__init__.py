"""Studies above the agents and the aligners: comparisons of contenders on identical starts."""

from fibercouple.studies.compare import Comparison, Contender, agent_contender, aligner_contender, compare

__all__ = ["Comparison", "Contender", "agent_contender", "aligner_contender", "compare"]
