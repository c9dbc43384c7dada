"""Graph network building blocks shared by the project's graph policies (GraphDDPM, ARGG).

Every module works on batched dense node tensors ``(B, N, ·)`` over one fixed topology
(``edge_index`` (2, E), ``edge_type`` (E,)); see :class:`GraphStructure`.
"""

from lerobot_graphdiff.nn.egnn import EGCL, GlobalContext, MessageGeometry, egcl_stack
from lerobot_graphdiff.nn.embeddings import DiffusionStepEncoder, sinusoidal_embedding
from lerobot_graphdiff.nn.encoder import GraphEncoder, GraphEncoding
from lerobot_graphdiff.nn.film import FiLM, FiLMGenerator, apply_film
from lerobot_graphdiff.nn.graph import GraphStructure, masked_mean_pool

__all__ = [
    "EGCL",
    "DiffusionStepEncoder",
    "FiLM",
    "FiLMGenerator",
    "GlobalContext",
    "GraphEncoder",
    "GraphEncoding",
    "GraphStructure",
    "MessageGeometry",
    "apply_film",
    "egcl_stack",
    "masked_mean_pool",
    "sinusoidal_embedding",
]
