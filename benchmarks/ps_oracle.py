"""Counterfactual: how far would the learned policy get if its P/S were right?

The ablations find the wrist's pronation/supination (a velocity with no encoder) to be the channel
the policy learns last, and most failed trials to end with P/S not turned, turned the wrong way or
stopped short. This runs `hannes eval`'s closed loop (controller, safety filter, simulated user)
with the policy's P/S commands replaced by an oracle's, everything else the policy's own: for each
action of a chunk, the velocity that turns the true P/S angle (privileged: the sim's) towards the
trial's grasp plan, within the device's bound, integrated through the chunk as the device turns
it. If the policy lifts far more this way, P/S is what limits it; if not, the hand or F/E do too.

A diagnostic, not a policy: nothing here is a result of the project's policy.

    MUJOCO_GL=egl PYTHONPATH=src .venv/bin/python benchmarks/ps_oracle.py \
        --checkpoint runs/reproduce-v2/run/checkpoints/best --out runs/diag/ps-oracle
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import hannes_imitation.evaluate as evaluation
from hannes_imitation.control.interfaces import ActionChunk
from hannes_imitation.device import (
    CONTROL_PERIOD_S,
    WRIST_PS,
    WRIST_PS_DEG_PER_S_PER_UNIT,
    wrist_ps_after,
)
from hannes_imitation.tasks import SCENARIOS, SEEN_OBJECTS

PS = 2  # the P/S column of an action


class PsOracle:
    """A policy runner whose P/S column is replaced by the oracle's (see the module's doc)."""

    def __init__(self, runner, sim):
        self.runner, self.sim = runner, sim

    def __getattr__(self, name):  # obs_steps, obs_stride, action_steps, reset, observe, ...
        return getattr(self.runner, name)

    def predict(self, observation) -> ActionChunk:
        chunk = self.runner.predict(observation)
        angle = float(np.degrees(self.sim.ps_angle))
        plan = float(np.degrees(self.sim.plan.ps_rad))
        low, high = WRIST_PS.low, WRIST_PS.high
        actions = chunk.actions.copy()
        turn_per_unit = WRIST_PS_DEG_PER_S_PER_UNIT * CONTROL_PERIOD_S  # degrees per period
        for k in range(len(actions)):
            actions[k, PS] = float(np.clip((plan - angle) / turn_per_unit, low, high))
            angle = wrist_ps_after(angle, actions[k, PS])
        return ActionChunk(actions, chunk.start_time)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--objects", nargs="+", default=list(SEEN_OBJECTS))
    parser.add_argument("--trials", type=int, default=1)
    parser.add_argument("--seed", type=int, default=evaluation.DEFAULT_SEED)
    args = parser.parse_args()
    policy_of = evaluation.make_policy
    evaluation.make_policy = lambda job, sim, seed: PsOracle(policy_of(job, sim, seed), sim)
    # one worker: the patched policy maker lives in this process
    report = evaluation.evaluate(
        args.checkpoint,
        SCENARIOS,
        args.objects,
        args.trials,
        args.out,
        workers=1,
        seed=args.seed,
        videos=2,
        inference="exact",
    )
    report["counterfactual"] = "P/S commands from an oracle (benchmarks/ps_oracle.py)"
    (args.out / "results.json").write_text(json.dumps(report, indent=2, default=str))
    overall = report["table"]["overall"]
    print(f"with the P/S oracle: {overall['successes']}/{overall['trials']} lifted")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
