"""The project's LeRobot env type ``robosuite``. Importing ``configuration_robosuite`` registers it."""
