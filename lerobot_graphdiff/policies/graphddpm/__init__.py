"""GraphDDPM: a DDPM over the joint nodes of the task's scene graph, conditioned by an EGNN graph encoder.

The package follows LeRobot's layout: ``configuration_graphddpm`` (registers the ``graphddpm`` type),
``modeling_graphddpm`` (``GraphDDPMPolicy``) and ``processor_graphddpm``
(``make_graphddpm_pre_post_processors``); the factory finds the last two by name.
"""
