"""The control runtime shared by the simulation and the real device: a receding-horizon
controller, the safety filter and watchdog between every policy and every prosthesis, keyboard
teleoperation, trial recording, and the `hannes record` and `hannes deploy` commands (`hannes
eval`, which runs this runtime in the simulation, is registered by the root `commands.py`)."""
