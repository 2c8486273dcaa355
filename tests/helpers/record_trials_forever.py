"""Runs fake trials into a trial store until killed (for the SIGKILL test), at the device's
real-time pace (a tick every 50 ms), so that blocks are written while a trial runs."""

import sys
import time

from hannes_imitation.control.controller import Controller, ControllerOptions
from hannes_imitation.control.fakes import FakeCamera, FakeClock, FakeProsthesis, FaultyPolicy
from hannes_imitation.control.trial_store import TrialStore

store = TrialStore(sys.argv[1])
for k in range(1000):
    clock = FakeClock()
    prosthesis = FakeProsthesis(clock)
    writer = store.begin({"index": k})

    def on_tick(tick, writer=writer):
        writer.add_tick(tick)
        time.sleep(0.05)

    controller = Controller(
        FaultyPolicy(k),
        prosthesis,
        FakeCamera(clock),
        clock,
        ControllerOptions(episode_s=2.0),
        on_tick=on_tick,
        on_chunk=writer.add_chunk,
    )
    with prosthesis:
        result = controller.run_trial()
    writer.close(result.summary())
    print(k, flush=True)
