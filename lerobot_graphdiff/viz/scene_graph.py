"""One episode's scene graph in 3D over time, in rerun (``graphdiff-viz``).

Logged entities (timelines ``frame_index`` and ``time``, seconds since the episode start):

- ``scene/nodes``: Points3D of the node positions, coloured by node type (annotation context on ``scene``),
  labelled with the node names;
- ``scene/edges/<edge_type>``: LineStrips3D, one segment per undirected edge, coloured by edge type;
- ``action/robot<r>``: Scalars of robot r's action (joint velocities / limit and gripper command);
- ``state/robot<r>``: Scalars of robot r's joint angles and finger positions.

:func:`visualize_episode` writes them to an .rrd file, a spawned viewer or a served web viewer.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_graphdiff.graph.features import ACTION, OBS_NODE_POSITIONS, OBS_STATE
from lerobot_graphdiff.graph.spec import STATE_DIM_PER_ROBOT
from lerobot_graphdiff.viz.episode import Episode, load_episode

logger = logging.getLogger(__name__)

SCENE = "scene"
NODES = f"{SCENE}/nodes"
EDGES = f"{SCENE}/edges"

NODE_TYPE_COLORS = {"ARM_JOINT": (255, 140, 0), "FINGER": (0, 160, 255), "OBJECT": (220, 30, 60)}
NODE_TYPE_RADII = {"ARM_JOINT": 0.02, "FINGER": 0.01, "OBJECT": 0.025}
EDGE_TYPE_COLORS = {
    "ROBOT_LINK": (170, 170, 170),
    "BASE_LINK": (150, 90, 255),
    "INTERACTION": (60, 200, 90, 110),
    "OBJECT_ARM": (240, 200, 60, 50),  # the most numerous edges: faint and thin
}
EDGE_TYPE_RADII = {"ROBOT_LINK": 0.006, "BASE_LINK": 0.004, "INTERACTION": 0.002, "OBJECT_ARM": 0.001}
FALLBACK_COLOR = (255, 255, 255)
FALLBACK_RADIUS = 0.01


def undirected_edges(topology: dict) -> dict[str, np.ndarray]:
    """Edge type name -> (E, 2) node pairs, each undirected edge once (the topology stores both directions)."""
    src, dst = np.asarray(topology["edge_index"], dtype=np.int64)
    types = np.asarray(topology["edge_types"], dtype=np.int64)
    keep = src < dst
    pairs = {}
    for type_id, name in enumerate(topology["edge_type_names"]):
        mask = keep & (types == type_id)
        if mask.any():
            pairs[name.lower()] = np.stack([src[mask], dst[mask]], axis=1)
    return pairs


def build_blueprint(episode: Episode):
    import rerun.blueprint as rrb

    series = [rrb.TimeSeriesView(origin=f"action/robot{r}", name=f"action robot{r}") for r in range(episode.num_robots)]
    series.append(rrb.TimeSeriesView(origin="state", name="state"))
    return rrb.Blueprint(rrb.Horizontal(rrb.Spatial3DView(origin=SCENE, name="scene graph"), rrb.Vertical(*series)))


def log_static(rec, episode: Episode) -> None:
    """Coordinate frame, node-type classes and series names: everything that does not change over time."""
    import rerun as rr

    topology = episode.topology
    rec.log(SCENE, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    classes = [
        rr.AnnotationInfo(id=i, label=name, color=NODE_TYPE_COLORS.get(name, FALLBACK_COLOR))
        for i, name in enumerate(topology["node_type_names"])
    ]
    rec.log(SCENE, rr.AnnotationContext(classes), static=True)
    action_names = episode.feature_names[ACTION]
    state_names = episode.feature_names[OBS_STATE]
    for r, action_slice in enumerate(episode.robot_action_slices()):
        rec.log(f"action/robot{r}", rr.SeriesLines(names=action_names[action_slice]), static=True)
        state_slice = slice(r * STATE_DIM_PER_ROBOT, (r + 1) * STATE_DIM_PER_ROBOT)
        rec.log(f"state/robot{r}", rr.SeriesLines(names=state_names[state_slice]), static=True)


def log_episode(rec, episode: Episode) -> None:
    """Log every frame of ``episode`` to the recording stream ``rec``."""
    import rerun as rr

    topology = episode.topology
    positions = episode.columns[OBS_NODE_POSITIONS]
    num_nodes = len(topology["node_names"])
    if positions.shape[1:] != (num_nodes, 3):
        raise ValueError(
            f"{episode.repo_id}: {OBS_NODE_POSITIONS} has shape {positions.shape[1:]}, "
            f"expected ({num_nodes}, 3) from meta/graph_topology.json"
        )
    node_types = np.asarray(topology["node_types"])
    type_names = [topology["node_type_names"][t] for t in node_types]
    node_radii = [NODE_TYPE_RADII.get(name, FALLBACK_RADIUS) for name in type_names]
    edges = undirected_edges(topology)
    action = episode.columns[ACTION]
    state = episode.columns[OBS_STATE]
    action_slices = episode.robot_action_slices()

    log_static(rec, episode)
    for t in tqdm(range(episode.num_frames), desc=f"episode {episode.index}", unit="frame"):
        rec.set_time("frame_index", sequence=int(episode.columns["frame_index"][t]))
        rec.set_time("time", duration=float(episode.times[t]))
        pos = positions[t]
        rec.log(NODES, rr.Points3D(pos, class_ids=node_types, labels=topology["node_names"], radii=node_radii))
        for name, pairs in edges.items():
            color = EDGE_TYPE_COLORS.get(name.upper(), FALLBACK_COLOR)
            radius = EDGE_TYPE_RADII.get(name.upper(), FALLBACK_RADIUS)
            rec.log(f"{EDGES}/{name}", rr.LineStrips3D(pos[pairs], colors=color, radii=radius))
        for r, action_slice in enumerate(action_slices):
            rec.log(f"action/robot{r}", rr.Scalars(action[t, action_slice]))
            rec.log(f"state/robot{r}", rr.Scalars(state[t, r * STATE_DIM_PER_ROBOT : (r + 1) * STATE_DIM_PER_ROBOT]))


def visualize_episode(
    root: str | Path,
    episode: int,
    repo_id: str | None = None,
    save: str | Path | None = None,
    serve: bool = False,
    web_port: int = 9090,
    grpc_port: int = 9876,
) -> Path | None:
    """Log episode ``episode`` of the dataset at ``root`` to rerun.

    ``save``: write an .rrd file there and return its path. Otherwise spawn a local viewer, or with ``serve``
    host a gRPC server + web viewer and block until Ctrl-C.
    """
    import rerun as rr

    data = load_episode(root, episode, repo_id)
    blueprint = build_blueprint(data)
    rec = rr.RecordingStream(f"graphdiff/{data.repo_id}/episode_{episode}")
    if save is not None:
        save = Path(save)
        save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(save, default_blueprint=blueprint)
    elif serve:
        server_uri = rec.serve_grpc(grpc_port=grpc_port, default_blueprint=blueprint)
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=server_uri)
        logger.info(f"Open http://localhost:{web_port} or run `rerun rerun+http://HOST:{grpc_port}/proxy`")
    else:
        rec.spawn(default_blueprint=blueprint)
    log_episode(rec, data)
    rec.flush()
    if save is not None:
        rec.disconnect()
        return save
    if serve:
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            logger.info("Ctrl-C received, stopping the server")
    return None
