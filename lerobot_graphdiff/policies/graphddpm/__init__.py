"""GraphDDPM: a DDPM over the joint nodes of the task's scene graph, conditioned by an EGNN graph encoder.

The package follows LeRobot's layout: ``configuration_graphddpm`` (registers the ``graphddpm`` type),
``modeling_graphddpm`` (``GraphDDPMPolicy``) and ``processor_graphddpm``
(``make_graphddpm_pre_post_processors``); LeRobot's factory finds the last two by name.

Training (the dataset must come from graphdiff-convert: it carries the graph columns and topology)::

    lerobot-train --policy.type=graphddpm --dataset.repo_id=local/lift --dataset.root=DIR \\
        --policy.push_to_hub=false --policy.device=cpu
    lerobot-train --config_path=configs/graphddpm_lift.json --dataset.root=DIR

Several processes (gloo DDP on CPU, NCCL on GPUs) go through accelerate; on a CPU-only machine use
``--multi_gpu`` (``--cpu --num_processes 2`` silently starts a single process)::

    accelerate launch --multi_gpu --num_processes 2 --num_machines 1 --mixed_precision no \\
        --dynamo_backend no -m lerobot_graphdiff.scripts.graphdiff_train --policy.type=graphddpm ...

(``graphdiff_train``, not ``lerobot.scripts.lerobot_train``: now and then a gloo run of the latter never leaves
torch's teardown after training, docs/commands.md).

``--policy.use_amp=true`` trains under bfloat16 autocast (faster on CPUs with AMX, measured on ARGG: docs/performance.md).
"""
