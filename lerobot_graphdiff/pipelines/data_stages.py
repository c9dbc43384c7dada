"""The job's data stages: scripted demos (robomimic layout) -> a LeRobotDataset, each reused when its inputs did
not change (:mod:`lerobot_graphdiff.pipelines.job_dirs`)."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from lerobot_graphdiff.pipelines.job_dirs import code_fingerprint, reuse_or_build
from lerobot_graphdiff.pipelines.stage_runner import CORES
from lerobot_graphdiff.resources import SOURCE_ROOT

if TYPE_CHECKING:
    from conversion.demos.generate_demos import GenerationReport
    from conversion.to_lerobot.convert import ConversionReport

DEMO_SEED = 0
DEMO_STYLE = "ph"
# Demo episodes and their open-loop verification run in one process per core (at most 4); the files and reports
# are the same for any number of workers.
DATA_WORKERS = max(1, min(4, CORES))
# A worker process costs ~10 s to start (it imports LeRobot and builds a sim), more than one demo takes, and the
# attempts still in flight when a generation has its demos are waited for: small stages run in this process.
MIN_ITEMS_PER_WORKER = 10


def data_workers(items: int) -> int:
    """Worker processes for a data stage of ``items`` demos or episodes: :data:`DATA_WORKERS`, fewer when there
    are less than :data:`MIN_ITEMS_PER_WORKER` items for each."""
    return max(1, min(DATA_WORKERS, items // MIN_ITEMS_PER_WORKER))


# The code each data stage runs: a change in it (or a new version of these libraries) makes a rerun rebuild the
# stage. The demos come from conversion/demos/ (the scripted experts, with the rotation helpers they import, and
# the robomimic writer) and the layout's key names; the dataset from all of conversion/.
DEMO_CODE = (
    "conversion/demos",
    "conversion/robomimic_layout.py",
    "lerobot_graphdiff/graph/rotation.py",
    "lerobot_graphdiff/sim",
)
# The job's open-loop check of a conversion replays this many episodes, spread evenly over the dataset: a 200-demo
# Transport dataset takes 20 min to replay in full on two cores, a sixth of the job's budget.
VERIFY_EPISODES = 50
DATASET_CODE = ("conversion", "lerobot_graphdiff/graph", "lerobot_graphdiff/sim")
DATA_LIBRARIES = ("lerobot", "robosuite", "mujoco")


@dataclass(frozen=True)
class PreparedData:
    """A converted dataset ready for lerobot-train, and the reports of the stages that made it."""

    task: str
    demo_file: Path
    dataset_root: Path
    repo_id: str
    train_episodes: list[int]  # robomimic's mask/train; the mask/valid episodes stay held out
    generation: GenerationReport
    conversion: ConversionReport


def generate_demo_file(task: str, num_demos: int, out: Path, seed: int = DEMO_SEED) -> tuple[GenerationReport, bool]:
    """``num_demos`` scripted demos (generation seed ``seed``) in robomimic's layout at ``out/demos/<task>_ph.hdf5``,
    reused from an earlier run of the job in ``out`` with the same task, number of demos and seed; returns
    ``(report, reused)``."""
    from conversion.demos.generate_demos import GenerationReport, generate_demos

    target = out / "demos" / f"{task.lower()}_{DEMO_STYLE}.hdf5"

    def build(partial: Path) -> dict:
        report = generate_demos(task, num_demos, partial, seed=seed, style=DEMO_STYLE, workers=data_workers(num_demos))
        return {**asdict(report), "output": str(target)}

    def decode(result: dict) -> GenerationReport:
        return GenerationReport(**{**result, "output": Path(result["output"])})

    inputs = {"task": task, "num_demos": num_demos, "seed": seed, "style": DEMO_STYLE}
    inputs["code"] = data_code(DEMO_CODE)
    return reuse_or_build(out, "demos", target, inputs, build, decode)


def convert_demos(generation: GenerationReport, out: Path) -> tuple[PreparedData, bool]:
    """Convert the demo file (with the open-loop verification of :data:`VERIFY_EPISODES` of its episodes) into a
    LeRobotDataset at ``out/dataset``, reused from an earlier run of the job in ``out`` that converted the same demo
    file (by content); returns ``(data, reused)``."""
    from conversion.to_lerobot.convert import ConversionReport, convert_robomimic_file
    from lerobot_graphdiff.evaluation.trajectory_metrics import episodes_in_mask

    dataset_root = out / "dataset"
    repo_id = f"local/{generation.task.lower()}"

    def build(partial: Path) -> dict:
        report = convert_robomimic_file(
            generation.output,
            partial,
            repo_id=repo_id,
            verify=True,
            workers=data_workers(min(VERIFY_EPISODES, generation.num_demos)),
            verify_episodes=VERIFY_EPISODES,
        )
        return {**asdict(report), "output": str(dataset_root)}

    demo_file = Path(generation.output)
    inputs = {
        "demos": str(demo_file),
        "demos_sha256": file_sha256(demo_file),
        "repo_id": repo_id,
        "verify_episodes": VERIFY_EPISODES,
        "code": data_code(DATASET_CODE),
    }
    conversion, reused = reuse_or_build(out, "dataset", dataset_root, inputs, build, lambda r: ConversionReport(**r))
    data = PreparedData(
        task=generation.task,
        demo_file=demo_file,
        dataset_root=dataset_root,
        repo_id=repo_id,
        train_episodes=episodes_in_mask(dataset_root, "train"),
        generation=generation,
        conversion=conversion,
    )
    return data, reused


def data_code(paths: Sequence[str]) -> str:
    """:func:`~lerobot_graphdiff.pipelines.job_dirs.code_fingerprint` of ``paths`` (relative to the directory
    holding the packages: the repository, or site-packages) and :data:`DATA_LIBRARIES`."""
    return code_fingerprint([SOURCE_ROOT / path for path in paths], DATA_LIBRARIES)


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's content."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def prepare_data(task: str, num_demos: int, out: Path, num_stages: int = 4, demo_seed: int = DEMO_SEED) -> PreparedData:
    """Both data stages in the job directory ``out`` (each reused where its inputs did not change), printing what
    each produced as stages 1 and 2 of ``num_stages``; the demos are generated with seed ``demo_seed``."""
    print(f"[1/{num_stages}] {num_demos} scripted {task} demos (seed {demo_seed})", flush=True)
    generation, reused = generate_demo_file(task, num_demos, out, seed=demo_seed)
    if reused:
        print(f"  reused {generation.output} (an earlier run made it with the same task, demos and seed)", flush=True)
    else:
        print("  " + generation.summary().replace("\n", "\n  "), flush=True)
    print(f"[2/{num_stages}] converting to a LeRobotDataset (with an open-loop check)", flush=True)
    data, reused = convert_demos(generation, out)
    conv = data.conversion
    if reused:
        print(f"  reused {data.dataset_root} (an earlier run converted the same demo file)", flush=True)
    print(
        f"  {conv.num_episodes} episodes, {conv.num_frames} frames at {data.dataset_root}; open-loop replay of "
        f"{conv.verify['num_episodes']} of them: {100 * conv.verify['success_rate']:.0f} % success",
        flush=True,
    )
    return data
