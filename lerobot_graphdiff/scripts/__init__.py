"""The ``graphdiff-*`` commands, one module each: argument parsing, console output and exit codes around the
library functions they call (as LeRobot keeps its commands in ``lerobot.scripts``)."""
