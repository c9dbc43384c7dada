"""Converting robomimic files into LeRobotDatasets: reading them (:mod:`.robomimic_reader`), replaying their
states into graph columns and joint-velocity labels (:mod:`.replay`), writing the dataset (:mod:`.convert`) and
checking it open-loop (:mod:`.verify`)."""
