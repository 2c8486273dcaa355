"""`hannes export --format onnx`: the graphs on ONNX Runtime give PyTorch's actions."""

import json
import sys

import pytest
import torch

from hannes_imitation import cli
from hannes_imitation.bench import random_policy
from hannes_imitation.errors import HannesError
from hannes_imitation.policy.checkpoint import save_policy
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.policy.fast import FastPolicy

from helpers.policy_inputs import normalized_gap, observation

pytest.importorskip("onnxscript")
pytest.importorskip("onnxruntime")

from hannes_imitation.policy import onnx_export
from hannes_imitation.policy.onnx_export import OnnxPolicy

# 4 DDPM steps keep the unrolled loop (and the export) short; the loop is the same for 10.
TINY = PolicyConfig(
    image_shape=(32, 32), down_dims=(16, 32), num_train_timesteps=4, num_inference_steps=4
)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """These tests check results; two torch threads crawl on a loaded 2-core machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def exported(tmp_path_factory, one_thread):
    """A checkpoint and its export, written by `hannes export`."""
    root = tmp_path_factory.mktemp("onnx")
    policy = random_policy(TINY, seed=2)
    save_policy(policy, root / "ckpt")
    cache = root / "cache"
    mp = pytest.MonkeyPatch()
    mp.setenv("HANNES_IMITATION_CACHE", str(cache))
    code = cli.main(["export", "--checkpoint", str(root / "ckpt"), "--out", str(root / "onnx")])
    mp.undo()
    assert code == 0
    return policy, root


def test_hannes_export_writes_the_graphs_and_checks_them(exported, capsys):
    policy, root = exported
    folder = root / "onnx"
    for name in ("encoder.onnx", "denoiser.onnx", "onnx_policy.json"):
        assert (folder / name).is_file()
    meta = json.loads((folder / "onnx_policy.json").read_text())
    assert meta["noise_draws"] == 4 and meta["frame_shape"] == [3, 96, 128]
    assert meta["policy"]["config"] == policy.config.to_dict()
    assert meta["policy"]["normalizer"] == policy.normalizer.to_dict()


@pytest.mark.parametrize("batch", [1, 3])
def test_the_onnx_runner_gives_the_pytorch_actions_for_the_same_generator(exported, batch):
    policy, root = exported
    runner = OnnxPolicy(root / "onnx", threads=1)
    images, encoders = observation(batch)
    eager = policy.predict(images, encoders, generator=torch.Generator().manual_seed(5))
    out = runner.predict(images, encoders, generator=torch.Generator().manual_seed(5))
    assert out.chunk.shape == eager.chunk.shape and out.executed.shape == (batch, 4, 3)
    # fp32 rounding only: ONNX Runtime's kernels differ from PyTorch's by CPU (at most 1.0e-4
    # measured on an AVX2 EPYC, 4 DDPM steps; well under 1e-4 on AVX-512 Xeons)
    assert normalized_gap(policy, out.chunk, eager.chunk) <= 5e-4


def test_the_onnx_runner_caches_frames_and_checks_their_shape(exported):
    _, root = exported
    runner = OnnxPolicy(root / "onnx", threads=1)
    images, encoders = observation(1)
    noise = runner.draw_noise(1, torch.Generator().manual_seed(0))
    runner.observe(images[0, 0].permute(1, 2, 0).numpy(), key="t0")  # (H, W, 3) as it arrives
    cached = runner.predict(images, encoders, noise=noise, frame_keys=("t0", "t1")).chunk
    plain = runner.predict(images, encoders, noise=noise).chunk
    torch.testing.assert_close(cached, plain)
    with pytest.raises(HannesError, match="takes frames of shape"):
        runner.encode(torch.zeros((1, 3, 48, 64), dtype=torch.uint8))


def test_the_controller_runs_the_onnx_runner_as_it_runs_the_eager_policy(exported):
    """`DiffusionPolicyRunner` over an export: the eager policy's chunk from the same seed."""
    import numpy as np

    from hannes_imitation.control.interfaces import PolicyObservation
    from hannes_imitation.control.policies import DiffusionPolicyRunner

    policy, root = exported
    images, encoders = observation(1)
    frames = images[0].permute(0, 2, 3, 1).numpy()
    seen = PolicyObservation(frames, encoders[0].numpy(), np.array([0.0, 0.05]))
    onnx = DiffusionPolicyRunner(OnnxPolicy(root / "onnx", threads=1), seed=4)
    eager = DiffusionPolicyRunner(policy, seed=4)
    assert onnx.inference == "onnx" and eager.inference == "eager"
    gap = np.abs(onnx.predict(seen).actions - eager.predict(seen).actions).max()
    assert gap <= 1e-3 * 100  # units of the hand's 0..100: the exact path's 1e-4 of range


def test_fast_policy_runs_its_loop_on_onnx_runtime_from_the_cached_graph(exported, monkeypatch):
    policy, root = exported
    monkeypatch.setenv("HANNES_IMITATION_CACHE", str(root / "cache"))  # filled by the export
    graphs = list((root / "cache" / "denoisers").glob("*.onnx"))
    assert len(graphs) == 1
    stamp = graphs[0].stat().st_mtime_ns
    images, encoders = observation(2)
    eager = policy.predict(images, encoders, generator=torch.Generator().manual_seed(9)).chunk
    fast = FastPolicy(policy, "exact", denoiser="onnxruntime")
    assert fast.denoiser_backend == "onnxruntime"
    out = fast.predict(images, encoders, generator=torch.Generator().manual_seed(9)).chunk
    assert normalized_gap(policy, out, eager) <= 1e-4
    assert graphs[0].stat().st_mtime_ns == stamp  # same weights: not exported again
    assert len(list((root / "cache" / "denoisers").glob("*.onnx"))) == 1


def test_user_errors_exit_2_with_one_line(exported, monkeypatch, capsys, tmp_path):
    _, root = exported
    ckpt = str(root / "ckpt")
    assert cli.main(["export", "--checkpoint", str(tmp_path / "none"), "--out", "x"]) == 2
    assert "is not a checkpoint" in capsys.readouterr().err
    assert cli.main(["export", "--checkpoint", ckpt, "--format", "tflite", "--out", "x"]) == 2
    assert "unknown export format 'tflite'" in capsys.readouterr().err
    with pytest.raises(HannesError, match="not an ONNX export"):
        OnnxPolicy(tmp_path)
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # as if it were not installed
    with pytest.raises(HannesError, match="onnxruntime"):
        OnnxPolicy(root / "onnx")
    with pytest.raises(HannesError, match="onnxruntime"):
        onnx_export.DenoiserSession(root / "onnx" / "denoiser.onnx")


def test_a_roll_estimator_is_in_the_encoder_graph(tmp_path):
    """The exported per-frame encoding carries the estimator's reading, so ONNX Runtime's
    actions are the eager policy's."""
    from dataclasses import replace

    policy = random_policy(replace(TINY, roll_estimator=True), seed=2)
    onnx_export.export_onnx(policy, tmp_path / "onnx")
    runner = OnnxPolicy(tmp_path / "onnx", threads=1)
    images, encoders = observation(2, seed=4)
    torch.testing.assert_close(
        runner.features(images), policy.frame_features(images), atol=1e-4, rtol=1e-4
    )
    out = runner.predict(images, encoders, generator=torch.Generator().manual_seed(1)).chunk
    ref = policy.predict(images, encoders, generator=torch.Generator().manual_seed(1)).chunk
    assert normalized_gap(policy, out, ref) <= 5e-4


def test_a_relative_hand_policys_graph_gives_device_units(tmp_path, monkeypatch):
    """`relative_hand_action`: the denoiser graph adds the hand's newest reading itself and
    keeps the hand within its range, so ONNX Runtime's chunk is the eager policy's, in device
    units."""
    from dataclasses import replace

    monkeypatch.setenv("HANNES_IMITATION_CACHE", str(tmp_path))
    policy = random_policy(replace(TINY, relative_hand_action=True), seed=2)
    images, encoders = observation(2, seed=4)
    encoders[..., 0] = torch.tensor([[10.0, 30.0], [50.0, 70.0]])  # the hand in device units
    runner = FastPolicy(policy, mode="exact", denoiser="onnxruntime")
    out = runner.predict(images, encoders, generator=torch.Generator().manual_seed(1)).chunk
    ref = policy.predict(images, encoders, generator=torch.Generator().manual_seed(1)).chunk
    assert normalized_gap(policy, out, ref) < 1e-4
    hand = ref[..., 0]  # reading + offset in 0..100 (the clipped sample), within 0..100
    assert (hand >= encoders[:, -1:, 0] - 1e-3).all() and hand.max() <= 100
    assert (hand == 100).any() and (hand < 100).any()
