"""lerobot_graphdiff: graph diffusion policies (GraphDDPM, ARGG) for robosuite tasks, as a LeRobot plugin.

Importing this package registers the project's policy and env types with LeRobot.
"""

__version__ = "0.1.0"

from lerobot_graphdiff.sim.notices import quiet_robosuite_import_notices  # noqa: E402

quiet_robosuite_import_notices()

# Registers the `graphddpm` and `argg` policy types with LeRobot (configuration modules only: cheap to import).
# Registers the `robosuite` env type with LeRobot (robosuite itself is imported only when an env is built).
from lerobot_graphdiff.envs import configuration_robosuite  # noqa: E402, F401
from lerobot_graphdiff.policies.argg import configuration_argg  # noqa: E402, F401
from lerobot_graphdiff.policies.graphddpm import configuration_graphddpm  # noqa: E402, F401
