"""ARGG: autoregressive generation of the action graph, one robot node per step, conditioned on the EGNN encoding
of the observation graph.

LeRobot's layout: ``configuration_argg`` (registers the ``argg`` type), ``modeling_argg`` (``ARGGPolicy``) and
``processor_argg`` (``make_argg_pre_post_processors``)::

    lerobot-train --policy.type=argg --dataset.repo_id=local/lift --dataset.root=DIR \\
        --policy.push_to_hub=false --policy.device=cpu
    lerobot-train --config_path=configs/argg_lift.json --dataset.root=DIR
"""
