"""FastPolicy: the fused sampler equals diffusers', exact mode gives the eager actions, fast mode
stays within 1 % of each DoF's range, and the frame cache encodes each frame once."""

import numpy as np
import pytest
import torch

from hannes_imitation.bench import random_policy
from hannes_imitation.device import DOFS
from hannes_imitation.errors import HannesError
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.policy.diffusion import make_scheduler
from hannes_imitation.policy.fast import FastPolicy, SamplerPlan, draw_noise, native_available

from helpers.policy_inputs import normalized_gap, observation

TINY = PolicyConfig(image_shape=(32, 32), down_dims=(16, 32), batch_size=4)
RANGES = torch.tensor([d.span for d in DOFS])
LOOPS = ["torch", "native"] if native_available() else ["torch"]


@pytest.fixture(autouse=True, scope="module")
def _cache_and_thread(cache_in_tmp_one_thread):
    """Every test of this module runs with conftest's temporary cache and one torch thread."""


@pytest.mark.parametrize(
    "sampler, steps, prediction",
    [
        ("ddpm", 10, "epsilon"),
        ("ddpm", 10, "sample"),
        ("ddim", 5, "epsilon"),
        ("ddim", 4, "sample"),
    ],
)
def test_the_plan_reproduces_the_diffusers_loop_and_its_noise_draws(sampler, steps, prediction):
    config = PolicyConfig(sampler=sampler, num_inference_steps=steps, prediction_type=prediction)
    scheduler = make_scheduler(config, sampler)
    plan = SamplerPlan.from_scheduler(make_scheduler(config, sampler), steps)

    def model(x, t):  # any deterministic "U-Net" will do
        return torch.tanh(1.7 * x + 0.05 * t) * 1.3

    g = torch.Generator().manual_seed(3)
    x = torch.randn((2, 8, 3), generator=g)
    scheduler.set_timesteps(steps)
    for t in scheduler.timesteps:
        x = scheduler.step(model(x, int(t)), t, x, generator=g).prev_sample
    after_eager = torch.rand(1, generator=g)

    g = torch.Generator().manual_seed(3)
    noise = draw_noise(plan, (2, 8, 3), g)
    assert torch.rand(1, generator=g) == after_eager  # the same number of draws
    y, drawn = noise[0], 1
    for k, t in enumerate(plan.timesteps):
        m = model(y, t)
        x0 = (plan.x0_x[k] * y + plan.x0_m[k] * m).clamp(-plan.clip, plan.clip)
        y = plan.prev_x0[k] * x0 + plan.prev_x[k] * y + plan.prev_m[k] * m
        if plan.noise_std[k] > 0:
            y, drawn = y + plan.noise_std[k] * noise[drawn], drawn + 1
    torch.testing.assert_close(y, x, rtol=1e-5, atol=1e-5)
    assert plan.noise_draws == (steps if sampler == "ddpm" else 1)


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"sampler": "ddim", "num_inference_steps": 5},
        {"vision_norm": "batch", "cond_predict_scale": False, "crop_shape": (28, 28)},
        {"prediction_type": "sample", "image_shape": (48, 64), "image_norm": "authors"},
        {"down_dims": (16, 32, 64), "horizon": 16, "action_steps": 8, "kernel_size": 5},
        {"roll_estimator": True},
    ],
    ids=[
        "ddpm",
        "ddim",
        "batchnorm-nofilmscale-crop",
        "sample-48x64-authors",
        "3-levels-k5",
        "roll-estimator",
    ],
)
def test_exact_mode_gives_the_eager_actions_for_the_same_generator(overrides):
    values = TINY.to_dict() | overrides
    policy = random_policy(PolicyConfig.from_dict(values), seed=1)
    if overrides.get("vision_norm") == "batch":  # non-trivial running statistics to fold
        for m in policy.vision.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
    images, encoders = observation(3)
    eager = policy.predict(images, encoders, generator=torch.Generator().manual_seed(7))
    for loop in LOOPS:  # the sampling loop in torch, and in C++ where a compiler exists
        fast = FastPolicy(policy, "exact", denoiser=loop)
        assert fast.denoiser_backend == loop
        out = fast.predict(images, encoders, generator=torch.Generator().manual_seed(7))
        assert out.chunk.shape == eager.chunk.shape == (3, policy.config.horizon, 3)
        assert normalized_gap(policy, out.chunk, eager.chunk) <= 1e-4, loop
        torch.testing.assert_close(out.executed, out.chunk[:, policy.config.executed_slice])


def test_fewer_ddim_steps_are_an_option_equal_to_a_ddim_configured_policy():
    from hannes_imitation.policy.diffusion import DiffusionPolicy

    ddpm = random_policy(TINY, seed=3)
    ddim_config = PolicyConfig.from_dict(
        TINY.to_dict() | {"sampler": "ddim", "num_inference_steps": 3}
    )
    ddim = DiffusionPolicy(ddim_config, ddpm.normalizer).eval()
    ddim.load_state_dict(ddpm.state_dict())
    images, encoders = observation(2)
    eager = ddim.predict(images, encoders, generator=torch.Generator().manual_seed(1)).chunk
    fast = FastPolicy(ddpm, "exact", denoiser="torch", sampler="ddim", steps=3)
    assert fast.plan.steps == 3 and fast.plan.noise_draws == 1
    out = fast.predict(images, encoders, generator=torch.Generator().manual_seed(1)).chunk
    assert normalized_gap(ddpm, out, eager) <= 1e-4
    assert FastPolicy(ddpm, denoiser="torch").plan.steps == 10  # the default: the model's own
    with pytest.raises(HannesError, match="ddpm sampler runs every train step"):
        FastPolicy(ddpm, denoiser="torch", sampler="ddpm", steps=5)


def test_global_generator_draws_the_same_noise_as_eager():
    policy = random_policy(TINY)
    images, encoders = observation(1)
    fast = FastPolicy(policy, "exact", denoiser="torch")
    torch.manual_seed(11)
    eager = policy.predict(images, encoders).chunk
    torch.manual_seed(11)
    out = fast.predict(images, encoders).chunk
    assert normalized_gap(policy, out, eager) <= 1e-4


def test_fast_mode_stays_within_one_percent_of_each_dof_range():
    policy = random_policy(PolicyConfig(), seed=0)  # the paper's model: 96x128, 10 DDPM steps
    images, encoders = observation(4, seed=5)
    exact = FastPolicy(policy, "exact", denoiser="torch")
    fast = FastPolicy(policy, "fast", denoiser="torch")
    a = exact.predict(images, encoders, generator=torch.Generator().manual_seed(3)).chunk
    b = fast.predict(images, encoders, generator=torch.Generator().manual_seed(3)).chunk
    gap = (a - b).abs() / RANGES
    assert float(gap.max()) <= 0.01
    assert not torch.equal(a, b)  # it is another computation (bf16), not the exact one


def test_one_observation_in_camera_layout_equals_the_batched_form():
    policy = random_policy(TINY)
    images, encoders = observation(1)
    fast = FastPolicy(policy, "exact", denoiser="torch")
    batched = fast.predict(images, encoders, generator=torch.Generator().manual_seed(2)).chunk
    frames_hwc = images[0].permute(0, 2, 3, 1).contiguous().numpy()  # (To, H, W, 3) uint8
    single = fast.predict(
        frames_hwc, encoders[0].numpy(), generator=torch.Generator().manual_seed(2)
    ).chunk
    torch.testing.assert_close(single, batched)


def test_frame_cache_encodes_each_keyed_frame_once_and_changes_nothing():
    policy = random_policy(TINY)
    fast = FastPolicy(policy, "exact", denoiser="torch", cache_frames=3)
    encoded = []
    encode = fast._encode
    fast._encode = lambda frames: encoded.append(len(frames)) or encode(frames)
    g = torch.Generator().manual_seed(4)
    frames = torch.randint(0, 256, (5, 96, 128, 3), generator=g).to(torch.uint8)
    encoders = torch.full((2, 2), 12000.0)
    fast.observe(frames[0], key=0.00)
    assert encoded == [1]
    noise = fast.draw_noise(1, torch.Generator().manual_seed(0))
    cached = fast.predict(frames[0:2], encoders, noise=noise, frame_keys=(0.00, 0.05)).chunk
    assert encoded == [1, 1]  # only the newest frame
    plain = fast.predict(frames[0:2], encoders, noise=noise).chunk
    assert encoded == [1, 1, 2]
    torch.testing.assert_close(cached, plain)
    fast.predict(frames[0:2], encoders, noise=noise, frame_keys=(0.00, 0.05))
    assert encoded == [1, 1, 2]  # both cached
    for i in (2, 3, 4):
        fast.observe(frames[i], key=i)
    assert list(fast._cache) == [2, 3, 4]  # least recently used first out
    fast.clear_cache()
    assert not fast._cache


def test_bad_requests_are_hannes_errors():
    policy = random_policy(TINY)
    with pytest.raises(HannesError, match="unknown inference mode"):
        FastPolicy(policy, "turbo")
    with pytest.raises(HannesError, match="unknown denoiser"):
        FastPolicy(policy, denoiser="tensorrt")
    fast = FastPolicy(policy, denoiser="torch")
    images, encoders = observation(2)
    with pytest.raises(HannesError, match="frame_keys needs batch 1"):
        fast.predict(images, encoders, frame_keys=(1, 2))
    with pytest.raises(HannesError, match="images must be"):
        fast.predict(images[0, 0, 0], encoders)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_cuda_graphs_give_the_eager_cuda_actions():
    policy = random_policy(TINY).cuda()
    images, encoders = (t.cuda() for t in observation(1))
    eager = policy.predict(images, encoders, generator=torch.Generator("cuda").manual_seed(1))
    fast = FastPolicy(policy, "exact")
    for _ in range(2):  # capture, then replay
        out = fast.predict(images, encoders, generator=torch.Generator("cuda").manual_seed(1))
        assert normalized_gap(policy, out.chunk.cpu(), eager.chunk.cpu()) <= 1e-4


def test_hannes_bench_reports_every_path_as_json(monkeypatch, tmp_path, capsys):
    import json

    from hannes_imitation import cli
    from hannes_imitation.policy import fast as fast_module
    from hannes_imitation.policy.checkpoint import save_policy

    monkeypatch.setattr(fast_module, "onnx_available", lambda: False)  # ONNX: test_onnx_export
    save_policy(random_policy(TINY), tmp_path / "ckpt")
    argv = ["bench", "--checkpoint", str(tmp_path / "ckpt"), "--runs", "3", "--json"]
    assert cli.main([*argv, "--train-steps", "1", "--threads", "1"]) == 0
    report = json.loads(capsys.readouterr().out)
    rows = {(r["path"], r["frames_encoded"]) for r in report["inference"]}
    assert ("eager fp32: DiffusionPolicy", 2) in rows
    assert ("exact: FastPolicy fp32, torch loop", 1) in rows
    assert ("fast: FastPolicy bf16, torch loop", 2) in rows
    if native_available():
        assert ("exact: FastPolicy fp32, C++ loop", 1) in rows
    for r in report["inference"]:
        assert r["median_ms"] > 0 and r["p99_ms"] >= r["median_ms"]
        if r["path"].startswith("exact"):
            assert r["max_deviation_normalized"] <= 1e-4
    assert [t["precision"] for t in report["training"]][:2] == ["fp32", "bf16"]
    assert all(t["samples_per_s"] > 0 for t in report["training"])
    assert sum(t["auto"] for t in report["training"] if t["device"] == "cpu") == 1
    assert report["machine"]["threads"] == 1
    assert cli.main(["bench", "--runs", "0"]) == 2
    assert np.isfinite(report["inference"][0]["hz"])
