"""Training the Diffusion Policy: one readable loop, resumable exactly.

A run folder holds everything about a run: ``run.json`` (dataset, preset), ``config.json``,
``split.json`` (the episodes of each side, by content), ``history.jsonl`` (one line per epoch),
``tensorboard/`` and ``checkpoints/{last,best}/``. ``last`` also holds the training state
(model, optimizer, LR schedule, EMA, RNG, epoch), so ``--resume`` continues where the run
stopped and ends where an uninterrupted run would: each epoch's data order comes from
(seed, epoch) alone, and validation draws its noise from its own seeded generator.

torch is imported inside the functions so that the rest of the CLI runs without it.
"""

from __future__ import annotations

import importlib.util
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .device import DOFS
from .errors import HannesError
from .policy.config import PRESETS, PolicyConfig, preset

RUN_FILE, CONFIG_FILE, SPLIT_FILE, HISTORY_FILE = (
    "run.json",
    "config.json",
    "split.json",
    "history.jsonl",
)
LAST, BEST, STATE_FILE = "checkpoints/last", "checkpoints/best", "training_state.pt"
POLICY_MODULES = ("torch", "torchvision", "diffusers", "safetensors", "tensorboard")
VAL_SEED_OFFSET = 1_000_003  # validation noise: fixed per run, independent of training RNG


@dataclass
class TrainResult:
    run_dir: Path
    epochs_done: int
    history: list[dict[str, Any]] = field(default_factory=list)
    best_val_action_error: float = float("inf")


def require_policy_extra(command: str) -> None:
    """A clear message instead of an ImportError when the policy's packages are missing."""
    missing = [m for m in POLICY_MODULES if importlib.util.find_spec(m) is None]
    if missing:
        raise HannesError(
            f"hannes {command} needs the policy extra ({', '.join(missing)} missing): "
            "run scripts/setup.sh, or pip install torch torchvision, then -e '.[policy]'"
        )


def resolve_device(device: str):
    import torch

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


class _Run:
    """The run folder and what is fixed for the run: config, split, normalizer, data."""

    def __init__(self, dataset, run_dir: Path, config: PolicyConfig | None, resume: bool):
        from .data.store import DatasetStore
        from .data.windows import (
            EpisodeSplit,
            dataset_fingerprint,
            episode_identities,
            episode_windows,
            split_episodes,
        )
        from .policy.normalizer import fit_normalizer

        self.dir = run_dir
        if resume:
            if not (run_dir / LAST / STATE_FILE).is_file():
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
        if not resume:
            run_dir.mkdir(parents=True, exist_ok=True)
            self.split.save(run_dir / SPLIT_FILE, self.store, identities)
            (run_dir / CONFIG_FILE).write_text(self.config.to_json())
            run_info = {"dataset": str(Path(dataset).resolve()), "fingerprint": self.fingerprint}
            (run_dir / RUN_FILE).write_text(json.dumps(run_info, indent=2))
        self.normalizer = fit_normalizer(self.store, self.split.train)

    def loader(self, part: str, shuffle_seed: int | None):
        import torch
        from torch.utils.data import DataLoader

        from .data.windows import WindowDataset

        c = self.config
        data = WindowDataset(self.store.path, self.windows[part], c.obs_steps, c.horizon)
        sampler = _EpochPermutation(len(data), shuffle_seed) if shuffle_seed is not None else None
        return DataLoader(
            data,
            batch_size=c.batch_size,
            sampler=sampler,
            num_workers=c.num_workers,
            persistent_workers=c.num_workers > 0,
            generator=torch.Generator().manual_seed(c.seed),  # keeps the global RNG untouched
            pin_memory=torch.cuda.is_available(),
        )


class _EpochPermutation:
    """A shuffling sampler whose order depends only on (seed, epoch): resumable."""

    def __init__(self, n: int, seed: int):
        self.n, self.seed, self.epoch = n, seed, 0

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        import torch

        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        return iter(torch.randperm(self.n, generator=g).tolist())


def _to(batch: dict, device) -> tuple:
    return tuple(batch[k].to(device, non_blocking=True) for k in ("images", "encoders", "actions"))


def evaluate(policy, loader, device, seed: int, autocast) -> dict[str, float]:
    """Validation noise-prediction loss and mean |error| of sampled chunks per DoF (units)."""
    import torch

    policy.eval()
    generator = torch.Generator(device).manual_seed(seed)
    loss_sum, error_sum, n = 0.0, torch.zeros(len(DOFS)), 0
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(seed)
        for batch in loader:
            images, encoders, actions = _to(batch, device)
            with autocast():
                loss_sum += policy.loss(images, encoders, actions).item() * len(actions)
                chunk = policy.predict(images, encoders, generator).chunk
            error_sum += (chunk.float() - actions).abs().mean(1).sum(0).cpu()
            n += len(actions)
    errors = (error_sum / n).tolist()
    metrics = {"val_loss": loss_sum / n, "val_action_error": sum(errors) / len(errors)}
    metrics.update({f"val_action_error/{d.name}": e for d, e in zip(DOFS, errors, strict=True)})
    return metrics


def train(
    dataset: str | Path | None,
    run_dir: str | Path,
    config: PolicyConfig | None = None,
    *,
    resume: bool = False,
    stop_after_epoch: int | None = None,
    device: str = "auto",
    progress: bool = True,
) -> TrainResult:
    """Train (or, with `resume`, continue) a run. `stop_after_epoch` ends this call early, as an
    interruption would, leaving a resumable run."""
    import torch
    from diffusers.optimization import get_cosine_schedule_with_warmup
    from diffusers.training_utils import EMAModel
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    from .policy.checkpoint import save_policy
    from .policy.diffusion import DiffusionPolicy

    run = _Run(dataset, Path(run_dir), config, resume)
    c, dev = run.config, resolve_device(device)
    train_loader = run.loader("train", shuffle_seed=c.seed)
    val_loader = run.loader("val", shuffle_seed=None)

    torch.manual_seed(c.seed)
    policy = DiffusionPolicy(c, run.normalizer).to(dev)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=c.lr, weight_decay=c.weight_decay)
    total_steps = len(train_loader) * c.epochs
    lr_schedule = get_cosine_schedule_with_warmup(optimizer, c.warmup_steps, total_steps)
    ema = EMAModel(policy.parameters(), use_ema_warmup=True, power=c.ema_power) if c.ema else None

    def autocast():
        return torch.autocast(dev.type, torch.bfloat16, enabled=c.mixed_precision == "bf16")

    result = TrainResult(run.dir, 0)
    if resume:
        state = torch.load(run.dir / LAST / STATE_FILE, map_location=dev, weights_only=True)
        policy.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        lr_schedule.load_state_dict(state["lr_schedule"])
        if ema is not None:
            ema.load_state_dict(state["ema"])
            ema.to(dev)
        torch.set_rng_state(state["rng"]["torch"].cpu())
        if dev.type == "cuda" and state["rng"].get("cuda") is not None:
            torch.cuda.set_rng_state(state["rng"]["cuda"].cpu())
        result = TrainResult(run.dir, state["epoch"], state["history"], state["best"])
    step = result.epochs_done * len(train_loader)
    last_epoch = min(c.epochs, stop_after_epoch or c.epochs)

    log = SummaryWriter(str(run.dir / "tensorboard"), purge_step=step if resume else None)
    bar = tqdm(
        total=(last_epoch - result.epochs_done) * len(train_loader),
        disable=not progress,
        unit="batch",
        dynamic_ncols=True,
    )
    try:
        for epoch in range(result.epochs_done, last_epoch):
            policy.train()
            train_loader.sampler.epoch = epoch
            loss_sum, seen, t0 = 0.0, 0, time.perf_counter()
            bar.set_description(f"epoch {epoch + 1}/{c.epochs}")
            for batch in train_loader:
                images, encoders, actions = _to(batch, dev)
                with autocast():
                    loss = policy.loss(images, encoders, actions)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if c.grad_clip is not None:
                    torch.nn.utils.clip_grad_norm_(policy.parameters(), c.grad_clip)
                optimizer.step()
                lr_schedule.step()
                if ema is not None:
                    ema.step(policy.parameters())
                step += 1
                loss_sum += loss.item() * len(actions)
                seen += len(actions)
                log.add_scalar("train/loss", loss.item(), step)
                log.add_scalar("train/lr", lr_schedule.get_last_lr()[0], step)
                bar.set_postfix(loss=f"{loss.item():.4f}")
                bar.update()
            elapsed = time.perf_counter() - t0

            if ema is not None:  # validate and publish the averaged weights
                ema.store(policy.parameters())
                ema.copy_to(policy.parameters())
            metrics = evaluate(policy, val_loader, dev, c.seed + VAL_SEED_OFFSET, autocast)
            record = {
                "epoch": epoch + 1,
                "step": step,
                "train_loss": loss_sum / seen,
                **metrics,
                "lr": lr_schedule.get_last_lr()[0],
                "samples_per_s": seen / elapsed,
            }
            result.history.append(record)
            result.epochs_done = epoch + 1
            for key, value in record.items():
                if key not in ("epoch", "step"):
                    log.add_scalar(f"epoch/{key}", value, step)
            extra = {"epoch": epoch + 1, "metrics": record}
            if metrics["val_action_error"] < result.best_val_action_error:
                result.best_val_action_error = metrics["val_action_error"]
                save_policy(policy, run.dir / BEST, run.fingerprint, extra)
            save_policy(policy, run.dir / LAST, run.fingerprint, extra)
            if ema is not None:
                ema.restore(policy.parameters())
            _save_state(run.dir / LAST / STATE_FILE, policy, optimizer, lr_schedule, ema, result)
            (run.dir / HISTORY_FILE).write_text(
                "".join(json.dumps(r) + "\n" for r in result.history)
            )
            if progress:
                tqdm.write(
                    f"epoch {epoch + 1}: train {record['train_loss']:.4f}  "
                    f"val {record['val_loss']:.4f}  action error "
                    f"{record['val_action_error']:.2f}  ({record['samples_per_s']:.0f} samples/s)"
                )
    finally:
        bar.close()
        log.close()
    return result


def _save_state(path: Path, policy, optimizer, lr_schedule, ema, result: TrainResult) -> None:
    """Plain tensors and numbers only, so it loads with torch.load(weights_only=True)."""
    import torch

    state = {
        "model": policy.state_dict(),
        "optimizer": optimizer.state_dict(),
        "lr_schedule": lr_schedule.state_dict(),
        "ema": ema.state_dict() if ema is not None else None,
        "rng": {
            "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state() if torch.cuda.is_available() else None,
        },
        "epoch": result.epochs_done,
        "history": result.history,
        "best": result.best_val_action_error,
    }
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def _cmd_train(args) -> int:
    require_policy_extra("train")
    if args.resume:
        if args.set or args.preset:
            raise HannesError("--resume continues a run with its own config: drop --preset/--set")
        if args.out and Path(args.out).resolve() != Path(args.resume).resolve():
            raise HannesError("--out and --resume name different run folders")
        result = train(
            args.dataset, args.resume, resume=True, device=args.device, progress=not args.quiet
        )
    else:
        if not args.out:
            raise HannesError("--out RUN_DIR is required (or --resume RUN_DIR)")
        config = preset(args.preset or "paper").with_overrides(args.set or [])
        result = train(args.dataset, args.out, config, device=args.device, progress=not args.quiet)
    print(
        f"trained {result.epochs_done} epochs; best val action error "
        f"{result.best_val_action_error:.3f}; checkpoints in {result.run_dir / 'checkpoints'}"
    )
    return 0


def register(commands) -> None:
    """Add `hannes train` to the CLI's subcommands."""
    p = commands.add_parser("train", help="train the Diffusion Policy on a dataset store")
    p.add_argument("--dataset", help="dataset store (default on --resume: the run's own)")
    p.add_argument("--out", help="run folder to create")
    p.add_argument("--preset", choices=sorted(PRESETS), help="configuration (default: paper)")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override one config value (JSON), e.g. --set epochs=10 --set ema=true",
    )
    p.add_argument("--resume", metavar="RUN_DIR", help="continue an interrupted run")
    p.add_argument("--device", default="auto", help="cpu, cuda, cuda:1 (default: auto)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or epoch lines")
    p.set_defaults(func=_cmd_train)
