"""Scripted robomimic-layout demonstrations (:mod:`.demos`) and the robomimic -> LeRobotDataset graph converter
(:mod:`.to_lerobot`); the layout's key names, shared by both, are in :mod:`.robomimic_layout`."""
