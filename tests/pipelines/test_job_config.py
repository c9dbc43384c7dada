"""What a job trains and how big it is: the config --policy and --task choose, its steps, the demo counts."""

import json
import re
from pathlib import Path

import pytest

from lerobot_graphdiff.pipelines import job_config
from lerobot_graphdiff.pipelines.job_config import FULL, QUICK, choose_config, default_config


def test_default_config_is_found_from_any_current_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = default_config("graphddpm", "Lift")
    assert config == Path(job_config.__file__).resolve().parents[2] / "configs" / "graphddpm_lift.json"
    assert config.is_file() and json.loads(config.read_text())["policy"]["type"] == "graphddpm"


def _write_config(directory: Path, name: str, policy_type: str) -> Path:
    path = directory / name
    path.write_text(json.dumps({"policy": {"type": policy_type}}))
    return path


def test_a_task_without_its_own_config_falls_back_to_the_lift_config_and_says_so(tmp_path, capsys):
    lift = _write_config(tmp_path, "graphddpm_lift.json", "graphddpm")
    transport = _write_config(tmp_path, "graphddpm_twoarmtransport.json", "graphddpm")
    assert default_config("graphddpm", "TwoArmTransport", tmp_path) == transport
    assert "note" not in capsys.readouterr().out
    assert default_config("graphddpm", "NutAssemblySquare", tmp_path) == lift
    assert f"NutAssemblySquare trains with the Lift config {lift}" in capsys.readouterr().out
    with pytest.raises(FileNotFoundError, match="pass --config"):
        default_config("argg", "Lift", tmp_path)


@pytest.mark.parametrize("config", sorted((Path(job_config.CONFIG_DIR)).glob("*.json")), ids=lambda p: p.name)
def test_a_full_job_trains_for_the_steps_its_config_holds(config):
    steps = json.loads(config.read_text())["steps"]
    assert FULL.steps_for(config) == steps and QUICK.steps_for(config) == QUICK.train_steps != steps


def test_square_jobs_generate_their_measured_demo_count():
    assert FULL.demos_for("NutAssemblySquare") == 800 and FULL.demos_for("Lift") == FULL.num_demos == 200
    assert QUICK.demos_for("NutAssemblySquare") == QUICK.num_demos == 2


@pytest.mark.parametrize("steps", [None, 0, "8000", 1.5])
def test_a_config_without_a_positive_step_count_is_refused_naming_the_file(tmp_path, steps):
    config = tmp_path / "bad.json"
    body = {"policy": {"type": "argg"}} | ({} if steps is None else {"steps": steps})
    config.write_text(json.dumps(body))
    with pytest.raises(ValueError, match=f"--config {re.escape(str(config))}: .*steps"):
        choose_config(config, "argg", "Lift")
