"""A PNG of one episode's per-joint actions over time (``graphdiff-plot-actions``).

One subplot per robot, one line per action dimension (7 joint velocities / JOINT_VELOCITY_LIMIT and the
gripper command, all in [-1, 1]), named from the dataset's feature names; the time axis is in seconds.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: the figure is only ever written to a file
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from lerobot_graphdiff.graph.features import ACTION  # noqa: E402
from lerobot_graphdiff.viz.episode import Episode, load_episode  # noqa: E402

SUBPLOT_SIZE = (10.0, 3.5)  # inches, per robot
DPI = 100


def plot_actions(episode: Episode) -> Figure:
    """The action figure of an already loaded episode (the caller owns it: ``plt.close(fig)`` when done)."""
    action = episode.columns[ACTION]
    names = episode.feature_names[ACTION]
    times = episode.times
    slices = episode.robot_action_slices()
    fig, axes = plt.subplots(
        len(slices),
        1,
        figsize=(SUBPLOT_SIZE[0], SUBPLOT_SIZE[1] * len(slices)),
        sharex=True,
        squeeze=False,
        layout="constrained",  # keeps the legends placed right of the axes inside the figure
    )
    for r, (ax, action_slice) in enumerate(zip(axes[:, 0], slices, strict=True)):
        for dim in range(action_slice.start, action_slice.stop - 1):
            ax.plot(times, action[:, dim], label=names[dim], linewidth=1.2)
        gripper = action_slice.stop - 1  # last entry of each robot's block
        ax.plot(times, action[:, gripper], label=names[gripper], color="black", linestyle="--", linewidth=1.5)
        ax.set_title(f"robot{r} ({episode.topology['robots'][r]})")
        ax.set_ylabel("action (normalised)")
        ax.set_ylim(-1.05, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small")
    axes[-1, 0].set_xlabel(f"time [s] ({episode.fps} fps)")
    fig.suptitle(f"{episode.repo_id} episode {episode.index}: {episode.task} ({episode.num_frames} frames)")
    return fig


def save_action_plot(
    root: str | Path, episode: int, output: str | Path, repo_id: str | None = None, dpi: int = DPI
) -> Path:
    """Plot episode ``episode`` of the dataset at ``root`` and write it to ``output`` (PNG); returns the path."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig = plot_actions(load_episode(root, episode, repo_id))
    try:
        fig.savefig(output, dpi=dpi)
    finally:
        plt.close(fig)
    return output
