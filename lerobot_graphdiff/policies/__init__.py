"""The project's LeRobot policies. Importing a policy's ``configuration_*`` module registers its type."""
