"""Scripted robomimic-layout demonstrations and the robomimic -> LeRobotDataset graph converter."""
