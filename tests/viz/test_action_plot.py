"""graphdiff-plot-actions: the figure's lines are the episode's actions, and the PNG is a real picture."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from PIL import Image

from lerobot_graphdiff.graph.features import ACTION
from lerobot_graphdiff.scripts.graphdiff_plot_actions import main
from lerobot_graphdiff.viz.action_plot import DPI, SUBPLOT_SIZE, plot_actions
from lerobot_graphdiff.viz.episode import episode_count, load_episode


def num_episodes(dataset) -> int:
    return episode_count(dataset.root, dataset.repo_id)


def test_lines_are_the_episode_actions(lift_dataset):
    episode = load_episode(lift_dataset.root, num_episodes(lift_dataset) - 1, lift_dataset.repo_id)
    fig = plot_actions(episode)
    try:
        (ax,) = fig.axes  # Lift: one robot, one subplot
        lines = ax.get_lines()
        assert [line.get_label() for line in lines] == episode.feature_names[ACTION]
        assert episode.feature_names[ACTION][0] == "robot0_joint1_velocity"
        for dim, line in enumerate(lines):
            np.testing.assert_array_equal(line.get_ydata(), episode.columns[ACTION][:, dim])
            np.testing.assert_allclose(line.get_xdata(), np.arange(episode.num_frames) / episode.fps)
    finally:
        plt.close(fig)


def test_cli_writes_png(lift_dataset, tmp_path, capsys):
    out = tmp_path / "plots" / "actions.png"
    main(["--root", str(lift_dataset.root), "--repo-id", lift_dataset.repo_id, "--episode", "0", "--output", str(out)])
    assert str(out) in capsys.readouterr().out
    image = Image.open(out)
    assert image.format == "PNG"
    assert image.size == (round(SUBPLOT_SIZE[0] * DPI), round(SUBPLOT_SIZE[1] * DPI))
    pixels = np.asarray(image.convert("RGB"))
    assert (pixels < 250).any(axis=-1).mean() > 0.02, "the plot is (nearly) blank"
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50, "expected coloured lines, not a flat image"


def test_unknown_episode_is_refused(lift_dataset, tmp_path):
    missing = num_episodes(lift_dataset)
    with pytest.raises(IndexError, match=f"episodes 0..{missing - 1}"):
        main(["--root", str(lift_dataset.root), "--episode", str(missing), "--output", str(tmp_path / "x.png")])
    assert not (tmp_path / "x.png").exists()
