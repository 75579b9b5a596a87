"""fibercouple: reinforcement learning for automated fiber coupling, on the optical table and a virtual testbed.

Importing the package registers the gymnasium env ``fibercouple/FiberCoupling-v0``.
"""

from importlib.metadata import PackageNotFoundError, version

import gymnasium

try:
    __version__ = version("fibercouple")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

if "fibercouple/FiberCoupling-v0" not in gymnasium.registry:
    gymnasium.register(
        id="fibercouple/FiberCoupling-v0",
        entry_point="fibercouple.env.fiber_env:FiberCouplingEnv",
        max_episode_steps=30,  # the paper's T; make_env() passes the config's value
    )

__all__ = ["__version__"]
