"""Training the Diffusion Policy: one readable loop, resumable exactly.

A run folder holds everything about a run: ``run.json`` (dataset, preset), ``config.json``,
``split.json`` (the episodes of each side, by content), ``history.jsonl`` (one line per epoch),
``tensorboard/`` and ``checkpoints/{last,best}/``. ``last`` also holds the training state
(model, optimizer, LR schedule, EMA, RNG, epoch), so ``--resume`` continues where the run
stopped and ends where an uninterrupted run would: each epoch's data order comes from
(seed, epoch) alone, and validation draws its noise from its own seeded generator.

The loop always runs under Hugging Face Accelerate. On one CPU or GPU the Accelerator changes
nothing (the batches and weights are those of a plain loop); under ``accelerate launch`` (one
process per GPU, or ``--cpu``) the run is data-parallel:

- ``batch_size`` is the global batch: every process takes batch_size/N samples of each batch of
  the same seeded epoch order (disjoint shards), so the steps per epoch and the learning-rate
  schedule do not depend on N. When the epoch's last batch is short it is filled up with the
  epoch's first samples, so that every process takes the same number of steps
  (``train_padding`` in the history counts them; ``train_samples`` counts the distinct windows).
- Only the main process validates, on the whole validation split with the same seeded noise
  whatever N, writes the run folder (checkpoints, state, history, TensorBoard) and shows the
  bar; the others wait for it at each epoch's end.
- ``last`` keeps every process's RNG state: resuming with the same number of processes is exact;
  with another number the main process restores its own and the others are re-seeded from
  (seed, rank, epoch), which is deterministic but not the uninterrupted run.

Speed: ``mixed_precision=auto`` (the default) trains in bf16 autocast where the hardware has
native bf16 and in fp32 elsewhere (`policy.precision`); a new run saves the resolved value in
its config, so ``--resume`` continues in the same arithmetic. The ResNet-18 trains channels-last.
The store's frames are decoded once into one uint8 array in RAM when they fit
(`data.windows.frames_in_memory`), and batches are gathered from it by array indexing.

torch and accelerate are imported inside the functions so that the rest of the CLI runs without.
"""

from __future__ import annotations

import functools
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .data.ps_turn import turn_balance_weights
from .data.schema import GRAVITY_KEY
from .data.store import DatasetStore
from .device import DOFS
from .errors import HannesError
from .policy.config import PolicyConfig
from .policy.precision import autocast, resolve_precision
from .training_state import load_state, process_seed, rng_state, save_state

RUN_FILE, CONFIG_FILE, SPLIT_FILE, HISTORY_FILE = (
    "run.json",
    "config.json",
    "split.json",
    "history.jsonl",
)
LAST, BEST, STATE_FILE = "checkpoints/last", "checkpoints/best", "training_state.safetensors"
VAL_SEED_OFFSET = 1_000_003  # validation noise: fixed per run, independent of training RNG
PROCESS_GROUP_TIMEOUT_S = 2 * 3600  # the other processes wait while the main one validates


def resumable(run_dir: Path) -> bool:
    """Whether `run_dir` holds a saved epoch to resume from (a run stopped before its first
    epoch holds none)."""
    return (run_dir / LAST / STATE_FILE).is_file()


def optimisation_seconds(run_dir: Path) -> tuple[int, float] | None:
    """Epochs and the seconds of their training loops, from the run's history: each epoch's
    samples (padding included) over its measured rate, so every epoch counts whatever
    interruptions and resumes came between them. None without a history."""
    path = run_dir / HISTORY_FILE
    if not path.exists():
        return None
    epochs = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    seen = (e["train_samples"] + e.get("train_padding", 0) for e in epochs)
    return len(epochs), sum(n / e["samples_per_s"] for n, e in zip(seen, epochs, strict=True))


@dataclass
class TrainResult:
    run_dir: Path
    epochs_done: int
    history: list[dict[str, Any]] = field(default_factory=list)
    best_val_action_error: float = float("inf")


def resolve_device(device: str):
    import torch

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def make_accelerator(device: str = "auto"):
    """The Accelerator `train` uses unless given one: under `accelerate launch` its processes
    and devices come from the launcher; alone it is one process on `device`."""
    from datetime import timedelta

    import torch
    from accelerate import Accelerator, DataLoaderConfiguration, InitProcessGroupKwargs

    want = resolve_device(device)
    if want.type == "cuda" and not torch.cuda.is_available():
        raise HannesError(f"--device {device}: no CUDA device is available here")
    if want.type == "cuda" and want.index is not None and int(os.environ.get("WORLD_SIZE", 1)) < 2:
        torch.cuda.set_device(want)  # Accelerate's single device is the current one
    return Accelerator(
        cpu=want.type == "cpu",
        mixed_precision="no",  # precision is the run's config (recorded, kept on --resume)
        dataloader_config=DataLoaderConfiguration(split_batches=True, even_batches=True),
        kwargs_handlers=[
            InitProcessGroupKwargs(timeout=timedelta(seconds=PROCESS_GROUP_TIMEOUT_S))
        ],
    )


def _check_accelerator(accelerator, device: str, config: PolicyConfig) -> None:
    """Refuse what the loop would silently get wrong, before anything is written."""
    if device != "auto" and resolve_device(device).type != accelerator.device.type:
        raise HannesError(f"--device {device}, but this process runs on {accelerator.device}")
    if accelerator.mixed_precision != "no":
        raise HannesError(
            f"the Accelerator's mixed precision ({accelerator.mixed_precision}) is not used: "
            "set the run's with --set mixed_precision=bf16"
        )
    if accelerator.gradient_accumulation_steps != 1:
        raise HannesError("gradient accumulation is not supported: raise batch_size instead")
    if not accelerator.split_batches:
        raise HannesError("the Accelerator must split batches (batch_size is the global batch)")
    n = accelerator.num_processes
    if config.batch_size % n:
        raise HannesError(
            f"batch_size {config.batch_size} (the global batch) does not divide among {n} processes"
        )


class _Run:
    """The run folder and what is fixed for the run: config, split, normalizer, data."""

    def __init__(
        self,
        dataset,
        run_dir: Path,
        config: PolicyConfig | None,
        resume: bool,
        init_from: str | Path | None = None,
    ):
        from .data.windows import (
            EpisodeSplit,
            dataset_fingerprint,
            episode_identities,
            episode_windows,
            split_episodes,
        )
        from .policy.normalizer import fit_normalizer, relative_hand_normalizer

        self.dir = run_dir
        if resume:
            if not resumable(run_dir):
                raise HannesError(f"{run_dir} holds no resumable run (no {LAST}/{STATE_FILE})")
            recorded = json.loads((run_dir / RUN_FILE).read_text())
            dataset = dataset or recorded["dataset"]
            self.config = PolicyConfig.from_json((run_dir / CONFIG_FILE).read_text())
        else:
            if (run_dir / CONFIG_FILE).exists():
                raise HannesError(
                    f"{run_dir} already holds a run: continue it with --resume {run_dir} "
                    "or choose a new --out"
                )
            if dataset is None:
                raise HannesError("--dataset is required for a new run")
            self.config = config or PolicyConfig()
        self.store = DatasetStore(dataset)
        if self.config.reads_gravity and GRAVITY_KEY not in self.store.optional_keys:
            raise HannesError(
                f"gravity_loss_weight and roll_estimator need demonstrations that record "
                f"{GRAVITY_KEY} (simulated ones, collected by this version); {dataset} has none"
            )
        identities = episode_identities(self.store)
        self.fingerprint = dataset_fingerprint(identities)
        if resume:
            self.split = EpisodeSplit.load(run_dir / SPLIT_FILE, identities)
        else:
            self.split = split_episodes(identities, self.config.val_ratio, self.config.split_seed)
        c = self.config
        self.windows = {}
        for part in ("train", "val"):
            episodes = getattr(self.split, part)
            self.windows[part] = episode_windows(
                self.store, episodes, c.obs_steps, c.horizon, c.action_steps
            )
            if len(self.windows[part]) == 0:
                shortest = c.horizon - c.obs_steps - c.action_steps + 2
                raise HannesError(
                    f"the {part} episodes give no training window: "
                    f"episodes need at least {shortest} steps"
                )
        self._identities, self._dataset = identities, dataset
        self._init_from = str(Path(init_from).resolve()) if init_from else None
        self.normalizer = fit_normalizer(self.store, self.split.train)
        if c.relative_hand_action:
            self.normalizer = relative_hand_normalizer(
                self.normalizer, self.store, self.windows["train"], c.obs_steps, c.horizon
            )

    def resolve_precision(self, device) -> None:
        """A new run's "auto" precision decided for `device`, before the config is written."""
        from dataclasses import replace

        resolved = resolve_precision(self.config.mixed_precision, device)
        self.config = replace(self.config, mixed_precision=resolved)

    def write(self) -> None:
        """Create a new run's folder (the main process, once every process has checked it)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        self.split.save(self.dir / SPLIT_FILE, self.store, self._identities)
        (self.dir / CONFIG_FILE).write_text(self.config.to_json())
        run_info = {"dataset": str(Path(self._dataset).resolve()), "fingerprint": self.fingerprint}
        if self._init_from:
            run_info["init_from"] = self._init_from
        (self.dir / RUN_FILE).write_text(json.dumps(run_info, indent=2))

    @functools.cached_property
    def frames(self):
        """The store's frames in RAM, decoded on first use; None when they do not fit."""
        from .data.windows import frames_in_memory

        return frames_in_memory(self.store)

    def _shuffler(self, part: str, seed: int):
        """The sampler of a shuffled side: a permutation per epoch, or with `turn_balance` a
        weighted draw."""
        windows, balance = self.windows[part], self.config.turn_balance
        if balance > 0:
            return _EpochDraw(turn_balance_weights(self.store, windows, balance), seed)
        return _EpochPermutation(len(windows), seed)

    def loader(self, part: str, shuffle_seed: int | None):
        """Batches of one side. Frames in RAM: gathered a batch at a time in this process (no
        workers: there is nothing left to overlap); otherwise streamed by `num_workers`."""
        import torch
        from torch.utils.data import DataLoader

        from .data.windows import BatchWindows, WindowDataset

        c = self.config
        gravity = c.reads_gravity
        if self.frames is not None:
            data = BatchWindows(
                self.frames,
                self.store,
                self.windows[part],
                c.obs_steps,
                c.horizon,
                c.obs_stride,
                gravity=gravity,
                ps_turn=c.ps_turn_input,
            )
            workers, collate = 0, BatchWindows.collate
        else:
            data = WindowDataset(
                self.store.path,
                self.windows[part],
                c.obs_steps,
                c.horizon,
                c.obs_stride,
                gravity=gravity,
                ps_turn=c.ps_turn_input,
            )
            workers, collate = c.num_workers, None
        sampler = None
        if shuffle_seed is not None:
            data, sampler = _Numbered(data), self._shuffler(part, shuffle_seed)
        return DataLoader(
            data,
            batch_size=c.batch_size,
            sampler=sampler,
            num_workers=workers,
            persistent_workers=workers > 0,
            collate_fn=collate,
            generator=torch.Generator().manual_seed(c.seed),  # keeps the global RNG untouched
            pin_memory=torch.cuda.is_available(),
        )


class _EpochPermutation:
    """A shuffling sampler whose order depends only on (seed, epoch): resumable."""

    def __init__(self, n: int, seed: int):
        self.n, self.seed, self.epoch = n, seed, 0

    def __len__(self) -> int:
        return self.n

    def set_epoch(self, epoch: int) -> None:  # called by Accelerate's prepared loader
        self.epoch = epoch

    def _generator(self):
        import torch

        return torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)

    def __iter__(self):
        import torch

        return iter(torch.randperm(self.n, generator=self._generator()).tolist())


class _EpochDraw(_EpochPermutation):
    """A weighted sampler: an epoch is len(weights) windows drawn with replacement in
    proportion to `weights`; like the permutation, its draws depend only on (seed, epoch)."""

    def __init__(self, weights, seed: int):
        import torch

        super().__init__(len(weights), seed)
        self.weights = torch.as_tensor(weights, dtype=torch.float64)

    def __iter__(self):
        import torch

        draws = torch.multinomial(self.weights, self.n, True, generator=self._generator())
        return iter(draws.tolist())


class _Numbered:
    """A dataset whose items also carry their index: the loop counts the windows it trained on
    (all processes together), which shows that the processes' shards are disjoint. A batched
    dataset (`__getitems__`) stays batched."""

    def __init__(self, data):
        self.data = data
        if hasattr(data, "__getitems__"):
            self.__getitems__ = self._getitems

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, index: int) -> dict:
        return {**self.data[index], "index": index}

    def _getitems(self, indices: list[int]) -> dict:
        import torch

        return {**self.data.__getitems__(indices), "index": torch.tensor(indices)}


def _loss_module(policy):
    """The policy's training loss as a module's forward: DistributedDataParallel synchronizes
    gradients only for what goes through forward. Its parameters are the policy's, in order."""
    import torch

    class PolicyLoss(torch.nn.Module):
        def __init__(self, policy):
            super().__init__()
            self.policy = policy

        def forward(self, images, encoders, actions, gravity=None):
            return self.policy.loss(images, encoders, actions, gravity)

    return PolicyLoss(policy)


def _to(batch: dict, device) -> tuple:
    """(images, encoders, actions, gravity) on `device`; gravity None where the batch has none."""
    return tuple(
        batch[k].to(device, non_blocking=True) if k in batch else None
        for k in ("images", "encoders", "actions", "gravity")
    )


def evaluate(policy, loader, device, seed: int, autocast) -> dict[str, float]:
    """Validation noise-prediction loss (the auxiliary target left out, so runs with and without
    it compare) and mean |error| of sampled chunks per DoF (units); with a gravity reader (the
    auxiliary head or the roll estimator), the mean angle between its gravity direction and the
    true one (degrees)."""
    import torch

    policy.eval()
    generator = torch.Generator(device).manual_seed(seed)
    loss_sum, error_sum, angle_sum, n = 0.0, torch.zeros(len(DOFS)), 0.0, 0
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(seed)
        for batch in loader:
            images, encoders, actions, gravity = _to(batch, device)
            with autocast():
                loss_sum += policy.loss(images, encoders, actions).item() * len(actions)
                chunk = policy.predict(images, encoders, generator).chunk
                if gravity is not None:
                    predicted = policy.read_gravity(images)
                    cosine = (predicted * gravity).sum(-1).clamp(-1.0, 1.0)
                    angle_sum += torch.rad2deg(torch.arccos(cosine)).mean(1).sum().item()
            error_sum += (chunk.float() - actions).abs().mean(1).sum(0).cpu()
            n += len(actions)
    errors = (error_sum / n).tolist()
    metrics = {"val_loss": loss_sum / n, "val_action_error": sum(errors) / len(errors)}
    if policy.config.reads_gravity:
        metrics["val_gravity_error_deg"] = angle_sum / n
    metrics.update({f"val_action_error/{d.name}": e for d, e in zip(DOFS, errors, strict=True)})
    return metrics


def _warn_if_accelerate_sets_precision(config: PolicyConfig) -> None:
    env_precision = os.environ.get("ACCELERATE_MIXED_PRECISION", "no")
    if env_precision not in ("no", config.mixed_precision):
        print(
            f"warning: accelerate's mixed precision {env_precision} is not used; the run's is "
            f"its config's ({config.mixed_precision}): --set mixed_precision=bf16",
            file=sys.stderr,
        )


def _optimization(policy, config: PolicyConfig, total_steps: int):
    """AdamW, its cosine schedule with warm-up, and the EMA of the weights (None without)."""
    import torch
    from diffusers.optimization import get_cosine_schedule_with_warmup
    from diffusers.training_utils import EMAModel

    c = config
    optimizer = torch.optim.AdamW(policy.parameters(), lr=c.lr, weight_decay=c.weight_decay)
    lr_schedule = get_cosine_schedule_with_warmup(optimizer, c.warmup_steps, total_steps)
    ema = EMAModel(policy.parameters(), use_ema_warmup=True, power=c.ema_power) if c.ema else None
    return optimizer, lr_schedule, ema


@dataclass
class _EpochTotals:
    """One epoch's training over all processes, and every process's RNG at its end."""

    epoch: int
    step: int  # optimizer steps so far
    loss_sum: float
    seen: float  # samples, padding included
    distinct: int  # distinct windows trained on
    elapsed_s: float
    rngs: list[dict]


@dataclass
class _Fit:
    """What the epochs of a run work on: the prepared loss module, optimizer and schedule, the
    EMA, and `policy` (unwrapped): what EMA, validation and saving see."""

    accelerator: Any
    config: PolicyConfig
    model: Any
    policy: Any
    optimizer: Any
    lr_schedule: Any
    ema: Any
    log: Any  # the TensorBoard writer on the main process, else None

    def autocast(self):
        return autocast(self.config.mixed_precision, self.accelerator.device)

    def train_epoch(self, loader, epoch: int, step: int, n_windows: int, bar) -> _EpochTotals:
        """One pass over this process's shard of the epoch, then the totals of all processes."""
        import torch
        from accelerate.utils import gather_object

        accelerator, c, dev = self.accelerator, self.config, self.accelerator.device
        self.model.train()
        loader.set_epoch(epoch)
        loss_sum, seen, t0 = 0.0, 0, time.perf_counter()
        counts = torch.zeros(n_windows, dtype=torch.int64, device=dev)
        bar.set_description(f"epoch {epoch + 1}/{c.epochs}")
        for batch in loader:
            images, encoders, actions, gravity = _to(batch, dev)
            counts.index_add_(0, batch["index"], torch.ones_like(batch["index"]))
            with self.autocast():
                loss = self.model(images, encoders, actions, gravity)
            self.optimizer.zero_grad(set_to_none=True)
            accelerator.backward(loss)
            if c.grad_clip is not None:
                accelerator.clip_grad_norm_(self.model.parameters(), c.grad_clip)
            self.optimizer.step()
            self.lr_schedule.step()
            if self.ema is not None:
                self.ema.step(self.policy.parameters())
            step += 1
            loss_sum += loss.item() * len(actions)
            seen += len(actions)
            mean_loss = accelerator.reduce(loss.detach(), "mean").item()  # all processes
            if self.log is not None:
                self.log.add_scalar("train/loss", mean_loss, step)
                self.log.add_scalar("train/lr", self.lr_schedule.get_last_lr()[0], step)
            bar.set_postfix(loss=f"{mean_loss:.4f}")
            bar.update()
        elapsed = time.perf_counter() - t0
        several = accelerator.num_processes > 1
        totals = torch.tensor(
            [loss_sum, seen], dtype=torch.float64, device=dev if several else "cpu"
        )
        loss_sum, seen = accelerator.reduce(totals, "sum").tolist()
        distinct = int((accelerator.reduce(counts, "sum") > 0).sum())
        rngs = gather_object([rng_state()]) if several else [rng_state()]
        return _EpochTotals(epoch, step, loss_sum, seen, distinct, elapsed, rngs)

    def publish_epoch(self, run: _Run, result: TrainResult, e: _EpochTotals, val_loader) -> dict:
        """On the main process: validate (with EMA, the averaged weights), record the epoch in
        `result` and the run folder (history, TensorBoard, checkpoints, training state)."""
        from .policy.checkpoint import save_policy

        policy, ema, c = self.policy, self.ema, self.config
        if ema is not None:
            ema.store(policy.parameters())
            ema.copy_to(policy.parameters())
        seed = c.seed + VAL_SEED_OFFSET
        metrics = evaluate(policy, val_loader, self.accelerator.device, seed, self.autocast)
        record = {
            "epoch": e.epoch + 1,
            "step": e.step,
            "train_loss": e.loss_sum / e.seen,
            **metrics,
            "lr": self.lr_schedule.get_last_lr()[0],
            "samples_per_s": e.seen / e.elapsed_s,
            "train_samples": e.distinct,
            "train_padding": int(e.seen) - e.distinct,
            "processes": self.accelerator.num_processes,
        }
        result.history.append(record)
        result.epochs_done = e.epoch + 1
        for key, value in record.items():
            if key not in ("epoch", "step", "processes"):
                self.log.add_scalar(f"epoch/{key}", value, e.step)
        extra = {"epoch": e.epoch + 1, "metrics": record}
        if metrics["val_action_error"] < result.best_val_action_error:
            result.best_val_action_error = metrics["val_action_error"]
            save_policy(policy, run.dir / BEST, run.fingerprint, extra)
        save_policy(policy, run.dir / LAST, run.fingerprint, extra)
        if ema is not None:
            ema.restore(policy.parameters())
        state = (policy, self.optimizer, self.lr_schedule, ema, result, e.rngs)
        save_state(run.dir / LAST / STATE_FILE, *state)
        (run.dir / HISTORY_FILE).write_text("".join(json.dumps(r) + "\n" for r in result.history))
        return record


def _epoch_line(record: dict) -> str:
    return (
        f"epoch {record['epoch']}: train {record['train_loss']:.4f}  val {record['val_loss']:.4f}"
        f"  action error {record['val_action_error']:.2f}  "
        f"({record['samples_per_s']:.0f} samples/s)"
    )


def train(
    dataset: str | Path | None,
    run_dir: str | Path,
    config: PolicyConfig | None = None,
    *,
    resume: bool = False,
    stop_after_epoch: int | None = None,
    device: str = "auto",
    progress: bool = True,
    accelerator=None,
    init_from: str | Path | None = None,
) -> TrainResult:
    """Train (or, with `resume`, continue) a run. `stop_after_epoch` ends this call early, as an
    interruption would, leaving a resumable run. `accelerator` (default: `make_accelerator`)
    must split batches and leave precision to the config. `init_from`: a new run starts from
    that checkpoint's weights (fine-tuning; `config` must build the same network) with its own
    optimizer, schedule and normalizer. Every process returns the result."""
    import torch
    from accelerate.utils import broadcast_object_list
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    from .policy.checkpoint import load_weights
    from .policy.diffusion import DiffusionPolicy

    accelerator = accelerator or make_accelerator(device)
    main, rank = accelerator.is_main_process, accelerator.process_index
    if resume and init_from:
        raise HannesError("--init-from starts a new run; --resume continues one: choose one")
    run = _Run(dataset, Path(run_dir), config, resume, init_from)
    if not resume:
        run.resolve_precision(accelerator.device)
    c, dev = run.config, accelerator.device
    _check_accelerator(accelerator, device, c)
    if main:
        _warn_if_accelerate_sets_precision(c)
    train_loader = run.loader("train", shuffle_seed=c.seed)
    steps_per_epoch = len(train_loader)  # global batches of batch_size, whatever the processes
    n_windows = len(train_loader.dataset)
    val_loader = run.loader("val", shuffle_seed=None) if main else None

    torch.manual_seed(c.seed)
    policy = DiffusionPolicy(c, run.normalizer).to(dev)
    if init_from and not resume:
        load_weights(policy, init_from, dev)
    accelerator.wait_for_everyone()  # every process has checked the folder before it is written
    if main and not resume:
        run.write()
    policy.vision.to(memory_format=torch.channels_last)  # oneDNN/cuDNN's fast layout
    optimizer, lr_schedule, ema = _optimization(policy, c, steps_per_epoch * c.epochs)
    result = TrainResult(run.dir, 0)
    if resume:
        parts = (policy, optimizer, lr_schedule, ema, accelerator, c.seed)
        state = load_state(run.dir / LAST / STATE_FILE, *parts)
        result = TrainResult(run.dir, state["epoch"], state["history"], state["best"])
    elif rank > 0:  # same initial weights everywhere, then each process its own noise
        torch.manual_seed(process_seed(c.seed, rank, 0))
    model, optimizer, train_loader, lr_schedule = accelerator.prepare(
        _loss_module(policy), optimizer, train_loader, lr_schedule
    )
    policy = accelerator.unwrap_model(model).policy  # what EMA, validation and saving see
    step = result.epochs_done * steps_per_epoch
    last_epoch = min(c.epochs, stop_after_epoch or c.epochs)

    log = None
    if main:
        log = SummaryWriter(str(run.dir / "tensorboard"), purge_step=step if resume else None)
    fit = _Fit(accelerator, c, model, policy, optimizer, lr_schedule, ema, log)
    bar = tqdm(
        total=(last_epoch - result.epochs_done) * len(train_loader),
        disable=not (progress and main),
        unit="batch",
        dynamic_ncols=True,
    )
    try:
        for epoch in range(result.epochs_done, last_epoch):
            totals = fit.train_epoch(train_loader, epoch, step, n_windows, bar)
            step = totals.step
            accelerator.wait_for_everyone()
            record = None
            if main:  # validate and publish
                record = fit.publish_epoch(run, result, totals, val_loader)
                if progress:
                    tqdm.write(_epoch_line(record))
            accelerator.wait_for_everyone()  # the epoch's checkpoints are all written
            if accelerator.num_processes > 1:
                record, best = broadcast_object_list([record, result.best_val_action_error])
                if not main:
                    result.history.append(record)
                    result.epochs_done, result.best_val_action_error = epoch + 1, best
    finally:
        bar.close()
        if log is not None:
            log.close()
    return result
