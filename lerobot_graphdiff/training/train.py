"""``lerobot-train`` with the training items held in memory, and three fixes (``graphdiff-train``,
:func:`use_cached_items`).

Same arguments, config files, checkpoints and logging as ``lerobot-train``: it *is* LeRobot's train loop, with
the dataset factory wrapped so that datasets without cameras are served from
:class:`~lerobot_graphdiff.training.cached_dataset.CachedFrameDataset` (GraphDDPM on Lift: 410-470 instead of
57-79 samples/s on 2 CPU cores, where LeRobotDataset's window construction is the bottleneck). Datasets with
cameras are passed through unchanged.

Three departures. A graph policy fine-tuned from a checkpoint (``--policy.path`` with a dataset) keeps the
checkpoint's normalisation statistics: lerobot-train rebuilds the pretrained pipeline with the dataset's raw ones,
without the graph processors' floor, under which a node feature that hardly varies in the demos is scaled by its
near-zero range (docs/results.md measured NaN commands from it). And, for exact resumes: LeRobot restores the
random state of a checkpoint before it builds the data iterator, whose base seed then takes one draw from torch's
global generator that the uninterrupted run took at step 0. The resumed run's diffusion noise and timesteps were
one draw off (different losses from step 4 on); and accelerate's loader wrapper reset the sampler's resumed epoch to
0, so a run resumed after its first epoch replayed the wrong shuffle. Here a resumed run goes on with the
uninterrupted run's epoch and random stream (:func:`_keep_random_stream_on_resume`). And a run of several CPU
processes (gloo) ends its processes once training is over and every process has passed the last barrier, without
the teardown in which torch 2.11's gloo process group can deadlock (:func:`_exit_gloo_ranks_without_teardown`).
"""

from __future__ import annotations

import functools
import logging
import os
import sys


def _cached_factory(make_train_eval_datasets):
    from lerobot_graphdiff.training.cached_dataset import cache_in_memory

    @functools.wraps(make_train_eval_datasets)
    def make_cached(cfg):
        train_dataset, eval_dataset = make_train_eval_datasets(cfg)
        if cfg.dataset.streaming:
            return train_dataset, eval_dataset
        return cache_in_memory(train_dataset), (None if eval_dataset is None else cache_in_memory(eval_dataset))

    return make_cached


def _episode_sampler(dataloader):
    """The ``EpisodeAwareSampler`` behind an (accelerate-prepared) train loader, or None."""
    from lerobot.datasets import EpisodeAwareSampler

    batch_sampler = getattr(dataloader, "batch_sampler", None)
    for candidate in (
        getattr(dataloader, "sampler", None),
        getattr(batch_sampler, "sampler", None),
        getattr(getattr(batch_sampler, "batch_sampler", None), "sampler", None),
    ):
        if isinstance(candidate, EpisodeAwareSampler):
            return candidate
    return None


def _keep_random_stream_on_resume(lerobot_train) -> None:
    """A resumed run (``load_training_state`` was called) goes on with the uninterrupted run's data order and random
    stream. Two things in lerobot-train 0.6.1 break that past the first epoch:

    - accelerate's loader wrapper calls ``set_epoch(self.iteration)`` on the sampler each time it starts a pass, and
      its ``iteration`` counts from 0 in the new process: the sampler's resumed epoch E became 0, so the run replayed
      epoch 0's shuffle from the saved offset (and every later epoch shifted by E). The wrapper now starts at E
      (upstream: huggingface/lerobot pull request 4692, open).
    - The first iterator draws its base seed from torch's global generator. Mid-epoch, the uninterrupted run drew
      nothing at that step, so the restored random state is put back after the draw; at an epoch boundary it drew
      the same (its next pass started there), so the draw stands.
    """
    import torch

    load_training_state, cycle = lerobot_train.load_training_state, lerobot_train.cycle
    restored = {"pending": False, "mid_epoch": True}

    @functools.wraps(load_training_state)
    def load_and_mark(*args, **kwargs):
        result = load_training_state(*args, **kwargs)
        restored["pending"] = True
        return result

    @functools.wraps(cycle)
    def cycle_from_resumed_epoch(dataloader):
        sampler = _episode_sampler(dataloader) if restored["pending"] else None
        if sampler is not None:
            state = sampler.state_dict()
            if hasattr(dataloader, "iteration"):
                dataloader.iteration = state["epoch"]
            restored["mid_epoch"] = state["start_index"] > 0
        return cycle(dataloader)

    make_iterator = torch.utils.data.DataLoader.__iter__

    @functools.wraps(make_iterator)
    def iterator_keeping_restored_state(self):
        if not restored["pending"]:
            return make_iterator(self)
        restored["pending"] = False
        if not restored["mid_epoch"]:
            return make_iterator(self)
        state = torch.get_rng_state()
        iterator = make_iterator(self)
        torch.set_rng_state(state)
        return iterator

    lerobot_train.load_training_state = load_and_mark
    lerobot_train.cycle = cycle_from_resumed_epoch
    torch.utils.data.DataLoader.__iter__ = iterator_keeping_restored_state


def _keep_checkpoint_stats_on_fine_tune(lerobot_train) -> None:
    """A graph policy fine-tuned from ``--policy.path`` keeps its checkpoint's normalisation statistics, as a resumed
    run does: lerobot-train would rebuild the pretrained pipeline's normaliser and unnormaliser with the dataset's raw
    statistics, skipping the floor the graph processors put on every range (``min_normalization_range``) and
    leaving the graph-position step (not overridden) on the checkpoint's scale, two sets of statistics at once."""
    from lerobot_graphdiff.policies.graph_config import GraphPolicyConfig

    make_processors = lerobot_train.make_pre_post_processors

    @functools.wraps(make_processors)
    def make_keeping_stats(*args, **kwargs):
        config = kwargs.get("policy_cfg", args[0] if args else None)
        if isinstance(config, GraphPolicyConfig) and kwargs.get("pretrained_path") is not None:
            for overrides, step in (
                ("preprocessor_overrides", "normalizer_processor"),
                ("postprocessor_overrides", "unnormalizer_processor"),
            ):
                if step in (kwargs.get(overrides) or {}):
                    step_overrides = {k: v for k, v in kwargs[overrides][step].items() if k != "stats"}
                    kwargs[overrides] = {**kwargs[overrides], step: step_overrides}
        return make_processors(*args, **kwargs)

    lerobot_train.make_pre_post_processors = make_keeping_stats


def use_cached_items(lerobot_train) -> None:
    """Patch LeRobot's train script module ``lerobot_train`` (``lerobot.scripts.lerobot_train``) in place: its
    dataset factory serves datasets without cameras from memory, a resumed run keeps the restored random stream
    (see the module docstring), and a graph policy fine-tuned from ``--policy.path`` keeps its checkpoint's
    normalisation statistics (:func:`_keep_checkpoint_stats_on_fine_tune`), and a gloo run's processes end without
    the gloo teardown (:func:`_exit_gloo_ranks_without_teardown`). Its ``main()`` is then ``graphdiff-train``."""
    lerobot_train.make_train_eval_datasets = _cached_factory(lerobot_train.make_train_eval_datasets)
    _keep_random_stream_on_resume(lerobot_train)
    _keep_checkpoint_stats_on_fine_tune(lerobot_train)
    _exit_gloo_ranks_without_teardown()


GLOO_EXIT_MESSAGE = "gloo run over: every rank passed the last barrier; ending the process without the gloo teardown"


def _exit_gloo_ranks_without_teardown() -> None:
    """``Accelerator.end_training`` of a gloo run (several CPU processes) ends the process once accelerate's own
    ``end_training`` has returned.

    lerobot-train's last statement is ``end_training()``, which destroys the process group; the DDP model's reducer
    still holds the gloo group, whose destructor then runs when ``train()`` returns. There, now and then, a rank
    never returns: ``py-spy dump --native`` of a hung rank showed its main thread in ``pthread_mutex_lock`` inside
    ``~ProcessGroupGloo`` under ``~Reducer`` (torch 2.11; 2 of ~6 runs in one session, once in CI, 0 of 14 in
    another). The destructor locks the group's work mutex while holding the GIL; a gloo worker thread still
    releasing the last barrier's work (whose tensors need the GIL) would hold that mutex: our reading, not seen.
    Every rank has passed ``wait_for_everyone()`` and every checkpoint is on disk by then, so ending the process
    there loses nothing, and no gloo destructor runs (the reducer still holds the destroyed group). NCCL runs keep
    accelerate's behaviour.
    """
    from accelerate import Accelerator

    end_training = Accelerator.end_training

    @functools.wraps(end_training)
    def end_training_or_exit(self):
        import torch.distributed as dist

        gloo_run = self.num_processes > 1 and dist.is_initialized() and dist.get_backend() == "gloo"
        end_training(self)
        if not gloo_run:
            return
        logging.info(GLOO_EXIT_MESSAGE)
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)

    Accelerator.end_training = end_training_or_exit
