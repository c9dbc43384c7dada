"""The multi-stage jobs: :mod:`.main_job` (``graphdiff-main``: demos -> dataset -> training -> evaluation),
:mod:`.compare` (``graphdiff-compare``: GraphDDPM against LeRobot's ``diffusion``) and the job directory they
share (:mod:`.job_dirs`)."""
