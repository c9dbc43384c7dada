"""Training helpers around LeRobot's own train loop."""
