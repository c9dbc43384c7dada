"""graphdiff-main's options: the output directory it refuses, the config that --policy, --task and --config
choose, and the demo count a job generates, also graphdiff-compare's (the stages stubbed: nothing is trained)."""

import json
from pathlib import Path

import pytest

from lerobot_graphdiff.pipelines import compare, job_config, main_job
from lerobot_graphdiff.pipelines.data_stages import DEMO_SEED
from lerobot_graphdiff.scripts import graphdiff_compare, graphdiff_main


class _Stop(Exception):
    """Raised by a stubbed stage: the test has seen what it wanted before any real work."""


def _snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() if p.is_file() else None for p in sorted(root.rglob("*"))}


def _stop(*args, **kwargs):
    raise _Stop


@pytest.mark.parametrize("as_cwd", [False, True])
def test_main_refuses_a_foreign_output_dir_and_leaves_it_untouched(tmp_path, monkeypatch, capsys, as_cwd):
    home = tmp_path / "home"
    (home / ".ssh").mkdir(parents=True)
    (home / ".ssh" / "id_ed25519").write_text("secret")
    (home / "thesis.tex").write_text("years of work")
    before = _snapshot(tmp_path)
    monkeypatch.setattr(main_job, "prepare_data", _stop)  # the directory must be refused before this stage
    if as_cwd:
        monkeypatch.chdir(home)
    for force in ([], ["--force"]):
        with pytest.raises(SystemExit) as exit_:
            graphdiff_main.main(["--quick", "--output-dir", "." if as_cwd else str(home), *force])
        assert exit_.value.code == 2
        assert "refusing to use or delete it" in capsys.readouterr().err
    assert _snapshot(tmp_path) == before


CONFIG_STEPS = 123


def _config_of(directory: Path, name: str, policy_type: str) -> Path:
    """A lerobot-train config file ``directory/name`` of ``policy_type`` training :data:`CONFIG_STEPS` steps."""
    path = directory / name
    path.write_text(json.dumps({"policy": {"type": policy_type}, "steps": CONFIG_STEPS}))
    return path


@pytest.fixture
def captured_training(tmp_path, monkeypatch):
    """main() up to its training stage, with stub configs and data: the config and kwargs train_stage got."""
    configs = tmp_path / "configs"
    configs.mkdir()
    for policy in ("graphddpm", "argg"):
        _config_of(configs, f"{policy}_lift.json", policy)
    monkeypatch.setattr(job_config, "CONFIG_DIR", configs)
    monkeypatch.setattr(main_job, "prepare_data", lambda *args, **kwargs: None)
    calls = []

    def train_stage(data, out, config, **kwargs):
        calls.append({"config": config, **kwargs})
        raise _Stop

    monkeypatch.setattr(main_job, "train_stage", train_stage)

    def run(*argv: str, quick: bool = True) -> dict:
        with pytest.raises(_Stop):
            graphdiff_main.main([*(["--quick"] if quick else []), "--output-dir", str(tmp_path / "job"), *argv])
        return calls[-1]

    return configs, run


@pytest.mark.parametrize(
    "argv, config, name",
    [
        ([], "argg_lift.json", "ARGG"),
        (["--task", "NutAssemblySquare"], "argg_lift.json", "ARGG"),
        (["--policy", "graphddpm"], "graphddpm_lift.json", "GraphDDPM"),
        (["--policy", "graphddpm", "--task", "NutAssemblySquare"], "graphddpm_lift.json", "GraphDDPM"),
        (["--policy", "argg", "--task", "TwoArmTransport"], "argg_lift.json", "ARGG"),
    ],
)
def test_policy_and_task_choose_the_config(captured_training, capsys, argv, config, name):
    configs, run = captured_training
    kwargs = run(*argv)
    assert kwargs["config"] == configs / config
    assert f"training {name} for 4 steps" in capsys.readouterr().out


def test_a_full_job_trains_for_the_configs_steps_unless_told_otherwise(captured_training):
    _, run = captured_training
    assert run("--policy", "argg", quick=False)["steps"] == CONFIG_STEPS
    assert run("--policy", "argg", "--train-steps", "9", quick=False)["steps"] == 9
    assert run("--policy", "argg")["steps"] == job_config.QUICK.train_steps


def test_a_config_of_another_policy_type_is_refused(captured_training, tmp_path, capsys):
    _, run = captured_training
    other = _config_of(tmp_path, "mine.json", "diffusion")
    with pytest.raises(SystemExit):
        graphdiff_main.main(["--quick", "--output-dir", str(tmp_path / "job"), "--config", str(other)])
    assert "pass --policy diffusion" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        graphdiff_main.main(["--task", "Square"])


@pytest.mark.parametrize(
    "script, pipeline", [(graphdiff_main, main_job), (graphdiff_compare, compare)], ids=["main", "compare"]
)
@pytest.mark.parametrize(
    "task, options, demos",
    [("NutAssemblySquare", [], 800), ("Lift", [], 200), ("NutAssemblySquare", ["--num-demos", "7"], 7)],
)
def test_a_job_generates_its_tasks_demo_count_unless_told(
    tmp_path, monkeypatch, capsys, script, pipeline, task, options, demos
):
    """Square's default is its measured 800 demos, the others' 200, in both commands and in their --help."""
    seen = _stop_at_prepare_data(monkeypatch, pipeline)
    with pytest.raises(_Stop):
        script.main(["--task", task, "--policy", "argg", "--output-dir", str(tmp_path / "job"), *options])
    assert seen["num_demos"] == demos
    with pytest.raises(SystemExit):
        script.main(["--help"])
    assert "default: 200; NutAssemblySquare: 800" in " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize("options, seed", [([], DEMO_SEED), (["--demo-seed", "5"], 5)])
def test_the_demo_seed_reaches_the_demo_stage(tmp_path, monkeypatch, options, seed):
    seen = _stop_at_prepare_data(monkeypatch, main_job)
    with pytest.raises(_Stop):
        graphdiff_main.main(["--quick", "--policy", "argg", "--output-dir", str(tmp_path / "job"), *options])
    assert seen["demo_seed"] == seed


def _stop_at_prepare_data(monkeypatch, pipeline) -> dict:
    """Makes ``pipeline.prepare_data`` record its demo count and keyword arguments in the dict returned, then
    stop the job with :class:`_Stop`."""
    seen = {}

    def record_and_stop(task, num_demos, out, **kwargs):
        seen.update(num_demos=num_demos, **kwargs)
        raise _Stop

    monkeypatch.setattr(pipeline, "prepare_data", record_and_stop)
    return seen
