"""The dead-reckoned P/S turn (`ps_turn_input`) against the simulation's true wrist angle: the
same quantity in a demonstration's store and in the controller's closed loop."""

from __future__ import annotations

import numpy as np

from hannes_imitation.control.controller import Controller, ControllerOptions
from hannes_imitation.data.ps_turn import received_ps_commands, turn_before_each_step
from hannes_imitation.device import wrist_ps_turn_deg
from hannes_imitation.sim import collect
from hannes_imitation.sim.backend import ExpertPolicy, SimTrial, trial_scene
from hannes_imitation.sim.env import GraspSim

#: the P/S servo follows its target a step or two behind (90 deg/s: 4.5 degrees a step)
LAG_DEG = 10.0


def test_a_recovery_demos_turn_includes_the_disturbance_and_tracks_the_wrist(monkeypatch):
    true_deg = []
    observe = GraspSim.observe

    def observed(sim):
        true_deg.append(np.degrees(sim.ps_angle))
        return observe(sim)

    monkeypatch.setattr(GraspSim, "observe", observed)
    demo = collect.run_demo("table", "004_sugar_box", 0, perturb_wrist=1.0)
    label = demo.label()
    disturbance = label["wrist_perturbation"]
    turn = turn_before_each_step(received_ps_commands(demo.actions[:, 2], label))
    truth = np.array(true_deg[: len(turn)]) - true_deg[0]
    assert np.abs(turn - truth).max() < LAG_DEG
    # without the disturbance the sum would miss the turn it caused
    expert_only = turn_before_each_step(demo.actions[:, 2])
    missed = abs(wrist_ps_turn_deg(disturbance["ps"], disturbance["duration_s"]))
    assert np.abs(expert_only - truth).max() > min(missed, 20.0)


class RecordingExpert(ExpertPolicy):
    """The scripted expert, keeping each observation's turn beside the true angle."""

    def reset(self) -> None:
        super().reset()
        self.pairs: list[tuple[float, float]] = []

    def predict(self, observation):
        self.pairs.append((observation.ps_turn_deg[-1], np.degrees(self.sim.ps_angle)))
        return super().predict(observation)


def test_the_controllers_turn_tracks_the_wrist_in_closed_loop():
    scene = trial_scene("shelf", "021_bleach_cleanser", 0, 0)
    trial = SimTrial(scene)
    start_deg = np.degrees(trial.sim.ps_angle)
    policy = RecordingExpert(trial.sim, scene.seed)
    controller = Controller(
        policy,
        trial.prosthesis,
        trial.camera,
        trial.clock,
        ControllerOptions(episode_s=4.0),
        user=trial.user(closes_hand=False),
        should_end=trial.should_end,
    )
    try:
        with trial.prosthesis:
            controller.run_trial()
    finally:
        trial.sim.close()
    turn, true = np.array(policy.pairs).T
    truth = true - start_deg
    assert np.abs(truth).max() > 25  # the expert turned the wrist
    assert np.abs(turn - truth).max() < LAG_DEG
