"""Pre/post-processors of ARGG: the graph policies' shared pipelines, under the name LeRobot's
factory looks up (``make_argg_pre_post_processors`` in ``processor_argg``).

See :func:`~lerobot_graphdiff.policies.graph_processors.make_graph_pre_post_processors`.
"""

from lerobot_graphdiff.policies.graph_processors import make_graph_pre_post_processors

make_argg_pre_post_processors = make_graph_pre_post_processors
