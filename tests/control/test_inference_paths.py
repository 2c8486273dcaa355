"""The control runtime's inference paths (`--inference fast|exact|eager`): exact and eager drive
the simulated hand identically on fixed seeds, the fast path's accuracy check picks the default,
and each chunk's request encodes only its newest frame (the others were observed on arrival)."""

import numpy as np
import pytest
import torch

from hannes_imitation.control.controller import Controller, ControllerOptions
from hannes_imitation.control.policies import (
    DiffusionPolicyRunner,
    inference_model,
    resolve_inference,
)
from hannes_imitation.errors import HannesError
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.policy.diffusion import DiffusionPolicy
from hannes_imitation.policy.normalizer import PolicyNormalizer, RangeNormalizer

SEEDS = (3, 11)


@pytest.fixture(autouse=True, scope="module")
def _cache_and_thread(cache_in_tmp_one_thread):
    """Every test of this module runs with conftest's temporary cache and one torch thread."""


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    normalizer = PolicyNormalizer(
        action=RangeNormalizer((0.0, 0.0, -30.0), (100.0, 100.0, 30.0)),
        encoders=RangeNormalizer((0.0, 0.0), (100.0, 100.0)),
    )
    return DiffusionPolicy(PolicyConfig(image_shape=(32, 32), down_dims=(16, 32)), normalizer)


def sim_trial(model, seed: int, episode_s: float = 1.5):
    """A short simulated trial on the real Hannes's integer commands; the commands sent and the
    trial's end. Integer commands: the real device's, and a closed loop whose camera sees the
    hand amplifies exact's 1e-6 differences through pixel flips, which rounding absorbs."""
    from hannes_imitation.evaluate import run_trial  # noqa: F401  (loads the sim's GL first)
    from hannes_imitation.sim.backend import SimCamera, SimClock, SimProsthesis, SimWorld
    from hannes_imitation.sim.env import GraspSim

    class IntegerSimProsthesis(SimProsthesis):
        integer_commands = True

    sim = GraspSim("shelf", "013_apple", seed)
    world = SimWorld(sim)
    prosthesis = IntegerSimProsthesis(world)
    commands = []
    controller = Controller(
        DiffusionPolicyRunner(model, seed=seed),
        prosthesis,
        SimCamera(world),
        SimClock(world),
        ControllerOptions(episode_s=episode_s),
        on_tick=lambda tick: commands.append(tick.command.copy()),
    )
    try:
        with prosthesis:
            result = controller.run_trial()
    finally:
        sim.close()
    return np.array(commands), (result.end, result.ticks, bool(sim.status.success))


@pytest.mark.parametrize("seed", SEEDS)
def test_exact_and_eager_give_the_same_trial_and_commands(policy, seed):
    eager_commands, eager_end = sim_trial(inference_model(policy, "eager"), seed)
    exact_commands, exact_end = sim_trial(inference_model(policy, "exact"), seed)
    assert exact_end == eager_end
    np.testing.assert_array_equal(exact_commands, eager_commands)
    assert np.ptp(eager_commands, axis=0).max() > 0  # the policy moved the hand


def test_fast_is_the_default_only_with_native_bf16_and_where_its_check_passes(policy, monkeypatch):
    from hannes_imitation.control import policies
    from hannes_imitation.policy import precision

    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: False)
    assert resolve_inference(policy, None) == ("exact", None)  # emulated bf16 is slower
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: True)
    mode, deviation = resolve_inference(policy, None)
    assert mode == ("fast" if deviation <= policies.FAST_TOLERANCE_PCT else "exact")
    monkeypatch.setattr(policies, "FAST_TOLERANCE_PCT", -1.0)
    assert resolve_inference(policy, None)[0] == "exact"
    assert resolve_inference(policy, "eager") == ("eager", None)
    with pytest.raises(HannesError, match="--inference"):
        resolve_inference(policy, "fastest")


def test_a_request_encodes_only_its_newest_frame(policy):
    """Frames observed as they arrive (the controller's `observe`) are not encoded again."""
    from hannes_imitation.control.interfaces import Frame, PolicyObservation
    from hannes_imitation.policy.fast import as_frames

    model = inference_model(policy, "fast")
    runner = DiffusionPolicyRunner(model, seed=0)
    encoded = []
    encode = model.encode
    model.encode = lambda frames: encoded.append(len(as_frames(frames))) or encode(frames)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (3, 96, 128, 3), dtype=np.uint8)
    runner.observe(Frame(0.0, images[0]))
    runner.observe(Frame(0.05, images[1]))
    observation = PolicyObservation(images[1:], np.zeros((2, 2)), np.array([0.05, 0.1]))
    chunk = runner.predict(observation)
    assert encoded == [1, 1, 1] and chunk.start_time == 0.1
    runner.reset()  # a new trial forgets the frames
    runner.predict(observation)
    assert encoded[-1] == 2
