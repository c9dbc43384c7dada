"""robosuite glue: env construction and the JOINT_VELOCITY controller contract."""
