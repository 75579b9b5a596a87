"""fibercouple: reinforcement learning for automated fiber coupling, on the optical table and a virtual testbed.

Importing the package registers the gymnasium env ``fibercouple/FiberCoupling-v0``.
"""

from importlib.metadata import PackageNotFoundError, version

import gymnasium

try:
    __version__ = version("fibercouple")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

for _id, _nondeterministic in (("fibercouple/FiberCoupling-v0", False), ("fibercouple/FiberCouplingLab-v0", True)):
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point="fibercouple.env.fiber_env:FiberCouplingEnv",
            max_episode_steps=30,  # the paper's T; make_env() passes the config's value
            nondeterministic=_nondeterministic,  # the lab env: a seed cannot replay real physics
        )

__all__ = ["__version__"]
