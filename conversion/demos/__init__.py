"""Making demonstrations: scripted experts (:mod:`.experts`) driving robosuite, recorded by
:mod:`.generate_demos` in robomimic's layout (:mod:`.robomimic_writer`)."""
