"""lerobot_graphdiff: graph diffusion policies (GraphDDPM, ARGG) for robosuite tasks, as a LeRobot plugin.

Importing this package registers the project's policy and env types with LeRobot.
"""

__version__ = "0.1.0"
