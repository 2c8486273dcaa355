"""The control runtime shared by the simulation and the real device: a receding-horizon
controller, the safety filter and watchdog between every policy and every prosthesis, keyboard
teleoperation, trial recording, and the `hannes record`, `hannes deploy`, `hannes eval` commands."""
