"""Pre/post-processors of GraphDDPM: the graph policies' shared pipelines, under the name LeRobot's
factory looks up (``make_graphddpm_pre_post_processors`` in ``processor_graphddpm``).

See :func:`~lerobot_graphdiff.policies.graph_processors.make_graph_pre_post_processors`.
"""

from lerobot_graphdiff.policies.graph_processors import make_graph_pre_post_processors

make_graphddpm_pre_post_processors = make_graph_pre_post_processors
