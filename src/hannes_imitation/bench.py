"""`hannes bench`: how fast the policy runs here, on every available inference path.

For each path (the eager `DiffusionPolicy`, `FastPolicy` exact and fast, the ONNX export on ONNX
Runtime, CUDA when there is a GPU) it prints the median and p99 observation-to-action latency at
batch 1, the rate, the speed-up over the eager path measured in the same run, and the largest
deviation of its actions from the eager ones for the same noise; then training samples/s at the
configuration's batch size. Two latencies per fast path:

- "2 frames": both observation frames are encoded in the call (a cold start);
- "newest": the previous frame was encoded when it arrived (`observe`), so the call encodes the
  newest frame only; this is the latency a control loop that observes every frame sees.

Training rows: fp32 and bf16 autocast (the two precisions `mixed_precision=auto` chooses
between), encoder channels-last as `hannes train` runs it; bf16 is fast only where the hardware
has native bf16 (AMX, AVX-512 BF16, a recent GPU), which the report's machine line says.

This is a benchmark, not a test: it asserts nothing (the tests check correctness).
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from .device import CAMERA, DOFS
from .policy.config import PolicyConfig
from .policy.precision import autocast, cpu_has_native_bf16, resolve_precision

DEFAULT_RUNS = 200
PRECISION_NAMES = {"no": "fp32", "bf16": "bf16"}
ROW_BUDGET_S = 30.0  # a slow path stops after this long (and at least 20 calls)
EXPORT_FORMATS = ("onnx",)  # kept here so that the CLI needs no torch to list them


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def time_calls(
    fn: Callable[[int], Any],
    runs: int,
    warmup: int = 5,
    before: Callable[[int], Any] | None = None,
    sync: Callable[[], Any] | None = None,
    budget_s: float | None = None,
    min_runs: int = 20,
):
    """Milliseconds of `fn(i)` for i in range(runs), after `warmup` untimed calls; `before(i)`
    runs untimed ahead of each call, `sync()` (e.g. CUDA synchronize) inside the timing. With
    `budget_s`, timing stops once that much time is spent and `min_runs` calls are timed."""
    import numpy as np

    times = []
    start = time.perf_counter()
    for i in range(-warmup, runs):
        spent = time.perf_counter() - start
        if budget_s is not None and len(times) >= min_runs and spent > budget_s:
            break
        if before is not None:
            before(i)
        if sync is not None:
            sync()
        t0 = time.perf_counter()
        fn(i)
        if sync is not None:
            sync()
        if i >= 0:
            times.append(time.perf_counter() - t0)
    return np.array(times) * 1000.0


def training_rate(
    policy, batches: Iterator[dict], steps: int, device, precision: str = "no"
) -> float:
    """Samples/s of full training steps (loss, backward, AdamW) as `hannes train` runs them
    (encoder channels-last, `precision` "no" or "bf16" autocast), after one warm-up step."""
    import torch

    config = policy.config
    policy.vision.to(memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(
        policy.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    policy.train()
    timed, t0 = 0, 0.0
    for i in range(steps + 1):
        batch = next(batches)
        if i == 1:
            if device.type == "cuda":
                torch.cuda.synchronize()
            t0 = time.perf_counter()
        with autocast(precision, device):
            loss = policy.loss(*(batch[k].to(device) for k in ("images", "encoders", "actions")))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if i >= 1:
            timed += len(batch["actions"])
    if device.type == "cuda":
        torch.cuda.synchronize()
    policy.eval()
    return timed / (time.perf_counter() - t0)


def random_policy(config=None, seed: int = 0):
    """A policy with random weights at `config` (default: the paper's), with the device's DoF
    ranges as action normalizer and encoders spanning 3000..27000 ticks."""
    import torch

    from .policy.diffusion import DiffusionPolicy
    from .policy.normalizer import PolicyNormalizer, RangeNormalizer

    torch.manual_seed(seed)
    normalizer = PolicyNormalizer(
        action=RangeNormalizer(tuple(d.low for d in DOFS), tuple(d.high for d in DOFS)),
        encoders=RangeNormalizer((3000.0, 3000.0), (27000.0, 27000.0)),
    )
    return DiffusionPolicy(config or PolicyConfig(), normalizer).eval()


def observations(policy, count: int, seed: int, device="cpu"):
    """`count` + 1 distinct frames and count encoder readings: observation i is frames
    (i, i + 1), so consecutive observations share a frame, as in a control loop."""
    import torch

    g = torch.Generator().manual_seed(seed)
    frames = torch.randint(
        0, 256, (count + policy.config.obs_steps, 3, *CAMERA.policy_shape[:2]), generator=g
    ).to(torch.uint8)
    ticks = policy.normalizer.encoders
    low, high = torch.tensor(ticks.low), torch.tensor(ticks.high)
    encoders = low + (high - low) * torch.rand(count, policy.config.obs_steps, 2, generator=g)
    return frames.to(device), encoders.to(device)


class _Path:
    def __init__(self, name: str, runner, device: str, note: str = ""):
        self.name, self.runner, self.device, self.note = name, runner, device, note


def _paths(policy, threads: int, log: Callable[[str], None]) -> tuple[list[_Path], dict]:
    """Every inference path available here, built, and how long building took."""
    import copy

    import torch

    from .policy.fast import FastPolicy, native_available, onnx_available

    paths, setup = [], {}

    def add(name: str, build: Callable[[], Any], device: str = "cpu") -> None:
        t0 = time.perf_counter()
        paths.append(_Path(name, build(), device))
        setup[name] = time.perf_counter() - t0

    native, onnx = native_available(), onnx_available()
    if native:
        add(
            "exact: FastPolicy fp32, C++ loop",
            lambda: FastPolicy(policy, "exact", denoiser="native"),
        )
    add("exact: FastPolicy fp32, torch loop", lambda: FastPolicy(policy, "exact", denoiser="torch"))
    if onnx:
        log("exporting the denoiser to ONNX (cached after the first run)...")
        add(
            "exact: FastPolicy fp32, ORT loop",
            lambda: FastPolicy(policy, "exact", denoiser="onnxruntime"),
        )
    if native:
        add(
            "fast: FastPolicy bf16, C++ loop", lambda: FastPolicy(policy, "fast", denoiser="native")
        )
    add("fast: FastPolicy bf16, torch loop", lambda: FastPolicy(policy, "fast", denoiser="torch"))
    if onnx:
        from .policy.onnx_export import OnnxPolicy, export_onnx

        def onnx_runner():
            folder = Path(tempfile.mkdtemp(prefix="hannes_bench_onnx_"))
            export_onnx(policy, folder)
            return OnnxPolicy(folder, threads)

        log("exporting the whole policy to ONNX...")
        add("ONNX: OnnxPolicy (export), ORT fp32", onnx_runner)
    else:
        log("onnx, onnxscript or onnxruntime not installed: the ONNX paths are skipped")
    if not native:
        log("no C++ compiler: the C++ loop paths are skipped")
    if torch.cuda.is_available():
        gpu = copy.deepcopy(policy).cuda().eval()
        add("eager fp32: DiffusionPolicy", lambda: EagerRunner(gpu), "cuda")
        add("exact: FastPolicy fp32, CUDA graphs", lambda: FastPolicy(gpu, "exact"), "cuda")
        add("fast: FastPolicy bf16, CUDA graphs", lambda: FastPolicy(gpu, "fast"), "cuda")
    return paths, setup


def latency_ms(runner, frames, encoders, to, runs, newest, device, sync):
    """Milliseconds per predict on observation i = frames (i, i + 1); with `newest`, frame i
    was observed (untimed) before the call, as a control loop observes each arriving frame."""
    import torch

    def call(i):
        i += 5  # the warm-up calls have i < 0
        keys = (i, i + 1) if newest else None
        g = torch.Generator(device).manual_seed(i)
        runner.predict(frames[i : i + to][None], encoders[i : i + 1], generator=g, frame_keys=keys)

    def before(i):
        runner.observe(frames[i + 5], key=i + 5)

    return time_calls(
        call, runs, before=before if newest else None, sync=sync, budget_s=ROW_BUDGET_S
    )


class EagerRunner:
    """DiffusionPolicy.predict with the runner interface (no frame cache)."""

    def __init__(self, policy):
        self.policy = policy

    def predict(self, images, encoders, generator=None, noise=None, frame_keys=None):
        return self.policy.predict(images, encoders, generator)


def run_bench(
    checkpoint: str | Path | None = None,
    threads: int = 2,
    runs: int = DEFAULT_RUNS,
    train_steps: int = 2,
    deviation_samples: int = 8,
    log: Callable[[str], None] = lambda line: None,
) -> dict[str, Any]:
    """Measure every path; returns the report that `format_report` prints."""
    import torch

    torch.set_num_threads(threads)
    load_before = _load()
    if checkpoint is not None:
        from .policy.checkpoint import load_policy

        policy, source = load_policy(checkpoint), str(checkpoint)
    else:
        policy, source = random_policy(), "random weights (seed 0), paper configuration"
    config = policy.config
    paths, setup = _paths(policy, threads, log)
    paths.insert(0, _Path("eager fp32: DiffusionPolicy", EagerRunner(policy), "cpu"))
    frames, encoders = observations(policy, deviation_samples, seed=1)
    references = _eager_references(policy, paths, frames, encoders)
    rows = []
    for path in paths:
        deviation = _deviation(policy, path, references[path.device], frames, encoders)
        rows += _latency_rows(policy, path, runs, deviation, log)
    base = {r["device"]: r["median_ms"] for r in rows if r["path"].startswith("eager")}
    for r in rows:
        r["speedup_vs_eager"] = base[r["device"]] / r["median_ms"]
        r["speedup_vs_cpu_eager"] = base["cpu"] / r["median_ms"]
    training = _training_rows(policy, train_steps, log) if train_steps > 0 else []
    return {
        "machine": _machine(threads, load_before),  # the load average after everything
        "policy": {
            "source": source,
            "image_shape": list(config.image_shape),
            "sampler": config.sampler,
            "steps": config.num_inference_steps,
        },
        "runs": runs,
        "setup_s": setup,
        "inference": rows,
        "training": training,
    }


def _eager_references(policy, paths: list[_Path], frames, encoders) -> dict[str, list]:
    """The eager path's chunks for the deviation check, on each device, from the same
    observations and generator seeds as the other paths' (a CUDA generator draws other numbers
    than a CPU one, hence one reference each)."""
    import torch

    to, references = policy.config.obs_steps, {}
    for path in paths:
        if path.device not in references:
            eager = next(p.runner for p in paths if p.device == path.device)
            references[path.device] = [
                eager.predict(
                    frames[i : i + to][None].to(path.device),
                    encoders[i : i + 1].to(path.device),
                    torch.Generator(path.device).manual_seed(i),
                ).chunk.cpu()
                for i in range(len(encoders))
            ]
    return references


def _deviation(policy, path: _Path, references: list, frames, encoders) -> tuple[float, float]:
    """A path's largest deviation from the eager chunks: normalized, and in % of a DoF's range."""
    import torch

    to, dev, normalize = policy.config.obs_steps, path.device, policy.normalizer.action.normalize
    ranges = torch.tensor([d.high - d.low for d in DOFS])
    worst_norm = worst_pct = 0.0
    for i, ref in enumerate(references):
        out = path.runner.predict(
            frames[i : i + to][None].to(dev),
            encoders[i : i + 1].to(dev),
            generator=torch.Generator(dev).manual_seed(i),
        ).chunk.cpu()
        worst_pct = max(worst_pct, float(((out - ref).abs() / ranges).max()) * 100)
        worst_norm = max(worst_norm, float((normalize(out) - normalize(ref)).abs().max()))
    return worst_norm, worst_pct


def _latency_rows(policy, path: _Path, runs: int, deviation, log) -> list[dict]:
    """A path's latency with every frame encoded and, with a frame cache, the newest only."""
    import numpy as np
    import torch

    dev, runner, to = path.device, path.runner, policy.config.obs_steps
    worst_norm, worst_pct = deviation
    sync = torch.cuda.synchronize if dev == "cuda" else None
    fr, enc = observations(policy, runs + 8, seed=2, device=dev)
    cached = (False,) if isinstance(runner, EagerRunner) else (False, True)
    rows = []
    for newest in cached:
        ms = latency_ms(runner, fr, enc, to, runs, newest, dev, sync)
        row = {
            "path": path.name,
            "device": dev,
            "frames_encoded": 1 if newest else to,
            "runs": len(ms),
            "median_ms": float(np.median(ms)),
            "p99_ms": float(np.percentile(ms, 99)),
            "hz": float(1000.0 / np.median(ms)),
            "max_deviation_normalized": worst_norm,
            "max_deviation_range_pct": worst_pct,
        }
        rows.append(row)
        log(
            f"{path.name} ({dev}, {row['frames_encoded']} frame(s) encoded): median "
            f"{row['median_ms']:.2f} ms, max deviation {worst_norm:.1e}"
        )
    return rows


def _training_rows(policy, train_steps: int, log) -> list[dict]:
    """Training samples/s on the CPU (and the GPU), in fp32 and bf16."""
    import copy

    import torch

    config, training = policy.config, []
    devices = [torch.device("cpu")]
    if torch.cuda.is_available():
        devices.append(torch.device("cuda"))
    for device in devices:
        for precision in ("no", "bf16"):
            model = copy.deepcopy(policy).to(device)
            name = PRECISION_NAMES[precision]
            log(f"training: {train_steps} steps at batch {config.batch_size}, {name}...")
            batches = synthetic_batches(policy, config.batch_size)
            rate = training_rate(model, batches, train_steps, device, precision)
            training.append(
                {
                    "device": device.type,
                    "batch_size": config.batch_size,
                    "precision": name,
                    "auto": resolve_precision("auto", device) == precision,
                    "samples_per_s": rate,
                }
            )
    return training


def _machine(threads: int, load_before) -> dict:
    import torch

    return {
        "cpu": _cpu_name(),
        "cores": os.cpu_count(),
        "native_bf16": cpu_has_native_bf16(),
        "threads": threads,
        "gpu": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
        "torch": torch.__version__,
        "onnxruntime": installed_version("onnxruntime"),
        "load_average_before": load_before,
        "load_average_after": _load(),
    }


def synthetic_batches(policy, batch_size: int) -> Iterator[dict]:
    """One random training batch of the camera's image size, repeated (compute speed only)."""
    import torch

    c = policy.config
    g = torch.Generator().manual_seed(3)
    batch = {
        "images": torch.randint(
            0, 256, (batch_size, c.obs_steps, 3, *CAMERA.policy_shape[:2]), generator=g
        ).to(torch.uint8),
        "encoders": 3000 + 24000 * torch.rand(batch_size, c.obs_steps, 2, generator=g),
        "actions": 100 * torch.rand(batch_size, c.horizon, 3, generator=g),
    }
    while True:
        yield batch


def installed_version(module: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(module)
    except PackageNotFoundError:
        return None


def format_report(report: dict[str, Any]) -> str:
    m, p = report["machine"], report["policy"]
    lines = [
        f"policy: {p['source']}; images {p['image_shape'][0]}x{p['image_shape'][1]}, "
        f"{p['steps']} {p['sampler'].upper()} steps, batch 1",
        f"machine: {m['cpu']}, {m['cores']} cores, {m['threads']} threads"
        + (", native bf16" if m.get("native_bf16") else ", no native bf16 (no AMX/AVX512-BF16)")
        + (f", GPU {m['gpu']}" if m["gpu"] else ", no GPU")
        + f"; torch {m['torch']}, onnxruntime {m['onnxruntime'] or '-'}; load average "
        f"{_fmt_load(m['load_average_before'])} before, {_fmt_load(m['load_average_after'])} after",
        "",
        f"{'path':38} {'dev':4} {'frames':>6} {'calls':>5} {'median ms':>9} {'p99 ms':>8} "
        f"{'Hz':>7} {'speed-up':>8} {'max dev':>9} {'% range':>8}",
    ]
    for r in report["inference"]:
        lines.append(
            f"{r['path']:38} {r['device']:4} {r['frames_encoded']:>6} {r['runs']:>5} "
            f"{r['median_ms']:>9.2f} "
            f"{r['p99_ms']:>8.2f} {r['hz']:>7.1f} {r['speedup_vs_eager']:>7.1f}x "
            f"{r['max_deviation_normalized']:>9.1e} {r['max_deviation_range_pct']:>8.3f}"
        )
    lines += [
        "",
        "frames: frames encoded in the call (1: the previous one was observed when it arrived);"
        f" calls: timed calls (a path stops after {ROW_BUDGET_S:.0f} s).",
        "speed-up: over the eager path on the same device in this run; max dev: largest "
        "|action - eager action| for the same noise, normalized units and % of the DoF's range.",
    ]
    for name, seconds in report["setup_s"].items():
        lines.append(f"setup: {name}: {seconds:.1f} s")
    for t in report["training"]:
        lines.append(
            f"training ({t['device']}, batch {t['batch_size']}, {t['precision']}"
            f"{', what auto picks here' if t.get('auto') else ''}): "
            f"{t['samples_per_s']:.1f} samples/s"
        )
    return "\n".join(lines)


def _fmt_load(load) -> str:
    return "/".join(f"{x:.2f}" for x in load) if load else "?"
