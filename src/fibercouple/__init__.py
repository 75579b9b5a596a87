"""fibercouple: reinforcement learning for automated fiber coupling, on the optical table and a virtual testbed.

Importing the package registers the gymnasium env ``fibercouple/FiberCoupling-v0``.
"""

from importlib.metadata import PackageNotFoundError, version

import gymnasium

try:
    __version__ = version("fibercouple")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

#: The env on the virtual testbed, and the same env on a real table (registered ``nondeterministic``: a seed cannot
#: replay real physics).
ENV_ID = "fibercouple/FiberCoupling-v0"
LAB_ENV_ID = "fibercouple/FiberCouplingLab-v0"

for _id, _nondeterministic in ((ENV_ID, False), (LAB_ENV_ID, True)):
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point="fibercouple.env.fiber_env:FiberCouplingEnv",
            max_episode_steps=30,  # the paper's T; make_env() passes the config's value
            nondeterministic=_nondeterministic,  # the lab env: a seed cannot replay real physics
        )

__all__ = ["ENV_ID", "LAB_ENV_ID", "__version__"]
