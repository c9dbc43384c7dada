"""The multi-stage jobs: :mod:`.main_job` (``graphdiff-main``: demos -> dataset -> training -> evaluation) and
:mod:`.compare` (``graphdiff-compare``: GraphDDPM against LeRobot's ``diffusion``), built from the same stages
(:mod:`.data_stages`, :mod:`.training_stage`, :mod:`.eval_stage`, run by :mod:`.stage_runner`, sized by
:mod:`.job_config`) in the job directory they share (:mod:`.job_dirs`, :mod:`.checkpoints`)."""
