"""Discovery shim: LeRobot imports installed distributions named ``lerobot_policy_*`` by that name.

Importing this module imports :mod:`lerobot_graphdiff`, where every policy and env registration lives.
"""

import lerobot_graphdiff  # noqa: F401
