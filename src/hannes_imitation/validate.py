"""Offline validation: the policy's executed actions against the recorded ones (paper Sec. IV-A).

For every step t of a held-out episode with To observations up to it, one chunk is sampled
(seeded) and its executed actions h = 0..Ta-1 are compared with the recorded references at
t + h. Errors are absolute and divided by each DoF's range (100, 100, 60), as in the paper's
Fig. 3; the authors' script kept raw units and h = 0 only. A constant-action baseline (the
training episodes' mean action) is scored on the same steps, to show the policy learned more.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .data.schema import ACTION_KEYS, GRAVITY_KEY, IMAGE_KEY
from .data.store import DatasetStore
from .device import DOFS, HAND
from .errors import HannesError
from .provenance import caption_figure, machine_label, policy_label
from .tasks import SCENARIO_TITLE, SCENARIOS
from .train import SPLIT_FILE, resolve_device

DOF_COLOURS = {"hand": "red", "wrist_FE": "green", "wrist_PS": "navy"}
STATS = ("mean", "median", "p90", "max")
EXAMPLE_EPISODES = 3
#: what reads the camera's gravity in a policy, by whether it has the roll estimator
GRAVITY_READERS = {
    False: "the auxiliary head (`gravity_loss_weight`)",
    True: "the roll estimator (`roll_estimator`)",
}


@dataclass
class EpisodeErrors:
    episode: int
    scenario: str
    object: str
    steps: np.ndarray  # (W,) step of each window's newest observation
    predicted: np.ndarray  # (W, Ta, 3) executed actions, device units; NaN past the end
    recorded: np.ndarray  # (W, Ta, 3) the references at t + h; NaN past the end
    baseline: np.ndarray  # (3,) the constant action


def _span() -> np.ndarray:
    return np.array([d.span for d in DOFS])


def select_episodes(spec: str, checkpoint, store, identities) -> tuple[list[int], list[int]]:
    """(episodes to validate, training episodes of the run or [] when unknown or when the store
    is not the run's)."""
    from .data.windows import EpisodeSplit
    from .policy.checkpoint import checkpoint_folder

    split_path = checkpoint_folder(checkpoint).parent.parent / SPLIT_FILE
    split = None
    if split_path.is_file():
        try:
            split = EpisodeSplit.load(split_path, identities)
        except HannesError:
            if spec == "val":
                raise
            # another store than the run's (new objects, say): its episodes are all held out
    train = list(split.train) if split else []
    if spec == "val":
        if split is None:
            raise HannesError(
                f"no {SPLIT_FILE} in the run folder of {checkpoint}: "
                "pass --episodes all or a comma list of episode indices"
            )
        return list(split.val), train
    if spec == "all":
        return list(range(store.n_episodes)), train
    try:
        chosen = sorted({int(part) for part in spec.split(",")})
    except ValueError:
        raise HannesError(
            f"--episodes must be val, all or indices like 0,4,7; got {spec!r}"
        ) from None
    bad = [e for e in chosen if not 0 <= e < store.n_episodes]
    if bad:
        raise HannesError(f"episodes {bad} out of range (store has {store.n_episodes})")
    return chosen, train


def predict_episode(policy, store, episode: int, generator, device, batch_size: int):
    """Executed actions for every step with To observations; recorded actions to match."""
    import torch

    from .data.windows import episode_lowdim, observation_steps

    c = policy.config
    data = store.episode(episode, (IMAGE_KEY, *ACTION_KEYS))
    length = len(data[IMAGE_KEY])
    images = torch.from_numpy(data[IMAGE_KEY]).permute(0, 3, 1, 2)
    encoders = torch.from_numpy(episode_lowdim(store, episode, c.ps_turn_input))
    actions = np.concatenate([data[k] for k in ACTION_KEYS], 1)
    newest = np.arange(c.obs_steps - 1, length)  # the newest observation of each window
    obs_index = observation_steps(newest, c.obs_lags)
    predicted = []
    for lo in range(0, len(newest), batch_size):
        idx = torch.from_numpy(obs_index[lo : lo + batch_size])
        chunk = policy.predict(images[idx].to(device), encoders[idx].to(device), generator)
        predicted.append(chunk.executed.float().cpu().numpy())
    predicted = np.concatenate(predicted) if predicted else np.zeros((0, c.action_steps, 3))
    target = newest[:, None] + np.arange(c.action_steps)[None, :]
    recorded = np.full((*target.shape, len(DOFS)), np.nan)
    inside = target < length
    recorded[inside] = actions[target[inside]]
    predicted = np.where(inside[..., None], predicted, np.nan)
    return newest, predicted, recorded


def each_frame(read, images: np.ndarray, device, batch_size: int):
    """`read` ((N, 1, 3, H, W) observations -> (N, 1, D)) of (T, H, W, 3) uint8 frames, each
    on its own (no frame history), in batches: (T, D)."""
    import torch

    frames = torch.from_numpy(images).permute(0, 3, 1, 2)
    out = []
    with torch.no_grad():
        for lo in range(0, len(frames), batch_size):
            out.append(read(frames[lo : lo + batch_size, None].to(device))[:, 0])
    return torch.cat(out)


def encode_each_frame(policy, images: np.ndarray, device, batch_size: int):
    """(T, frame_feature_dim) features of (T, H, W, 3) uint8 frames, each encoded on its own:
    what a per-frame probe reads."""
    return each_frame(policy.frame_features, images, device, batch_size)


def predict_gravity(policy, store, episode: int, device, batch_size: int):
    """The policy's gravity reading (head or estimator) for every frame of an episode, and
    the recorded one: two (T, 3) arrays in the camera frame."""
    data = store.episode(episode, (IMAGE_KEY, GRAVITY_KEY))
    predicted = each_frame(policy.read_gravity, data[IMAGE_KEY], device, batch_size)
    return predicted.cpu().numpy(), data[GRAVITY_KEY]


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles between unit vectors on the last axis, degrees."""
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def image_roll_deg(gravity: np.ndarray) -> np.ndarray:
    """Where gravity points in the picture (degrees from the image's down, towards its right):
    the camera's roll, the part of the direction a P/S turn changes most."""
    return np.degrees(np.arctan2(gravity[..., 0], -gravity[..., 1]))


def gravity_table(
    results: list[EpisodeErrors], gravity: dict[int, tuple], constant: np.ndarray
) -> dict:
    """Mean and 90th percentile angle between the head's and the recorded gravity, per frame,
    over all episodes, per scenario and per object; beside it the mean angle of `constant`, one
    direction for every frame (the training episodes' mean): what reading nothing scores."""
    groups = {"all": list(gravity)}
    for key in ("scenario", "object"):
        for r in results:
            groups.setdefault(f"{key}/{getattr(r, key)}", []).append(r.episode)
    table = {}
    for name, episodes in groups.items():
        errors = np.concatenate([angle_deg(*gravity[e]) for e in episodes])
        recorded = np.concatenate([gravity[e][1] for e in episodes])
        table[name] = {
            "frames": len(errors),
            "mean": float(errors.mean()),
            "p90": float(np.percentile(errors, 90)),
            "constant_mean": float(angle_deg(constant, recorded).mean()),
        }
    return table


def mean_direction(store, episodes) -> np.ndarray:
    """The unit mean of the episodes' recorded gravity."""
    mean = np.concatenate([store.episode(e, (GRAVITY_KEY,))[GRAVITY_KEY] for e in episodes]).mean(0)
    return mean / np.linalg.norm(mean)


def plot_gravity(results: list[EpisodeErrors], gravity: dict, path: Path, caption: str = ""):
    """The camera's roll as recorded and as the head reads it, for the example episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = _examples(results)
    fig, axes = plt.subplots(1, len(shown), figsize=(4 * len(shown), 3), squeeze=False)
    for ax, r in zip(axes[0], shown, strict=True):
        predicted, recorded = gravity[r.episode]
        ax.plot(image_roll_deg(recorded), color="black", label="recorded")
        ax.plot(image_roll_deg(predicted), color="navy", label="read from the frame")
        ax.set_title(f"episode {r.episode}: {r.scenario}, {r.object}", fontsize=9)
        ax.set_xlabel("step")
    axes[0, 0].set_ylabel("camera roll (deg)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    caption_figure(fig, caption)
    fig.savefig(path, dpi=150)
    plt.close(fig)


def error_table(results: list[EpisodeErrors]) -> list[dict]:
    """Rows of normalized |error| statistics by group (all / scenario / object) x h x DoF."""
    rows = []
    groups = [("all", "all", results)]
    for key in ("scenario", "object"):
        for name in sorted({getattr(r, key) for r in results}):
            groups.append((key, name, [r for r in results if getattr(r, key) == name]))
    for kind, name, members in groups:
        policy_err = np.concatenate([np.abs(r.predicted - r.recorded) for r in members]) / _span()
        base_err = np.concatenate([np.abs(r.baseline - r.recorded) for r in members]) / _span()
        horizons = [("all", slice(None))] + [(str(h), h) for h in range(policy_err.shape[1])]
        for h_name, h in horizons:
            for d_index, dof in enumerate(DOFS):
                values = policy_err[:, h, d_index].ravel()
                values = values[np.isfinite(values)]
                base = base_err[:, h, d_index].ravel()
                base = base[np.isfinite(base)]
                if not len(values):
                    continue
                rows.append(
                    {
                        "group": kind,
                        "name": name,
                        "horizon": h_name,
                        "dof": dof.name,
                        "n": len(values),
                        "mean": float(values.mean()),
                        "median": float(np.median(values)),
                        "p90": float(np.percentile(values, 90)),
                        "max": float(values.max()),
                        "baseline_mean": float(base.mean()),
                    }
                )
    return rows


def plot_error_distributions(results: list[EpisodeErrors], path: Path, caption: str = "") -> None:
    """The paper's Fig. 3: per scenario a violin and a box per DoF, normalized errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SCENARIOS), figsize=(8, 4), sharey=True)
    for ax, scenario in zip(axes, SCENARIOS, strict=True):
        ax.set_facecolor("#ebebeb")
        ax.set_title(SCENARIO_TITLE[scenario], fontsize=9)
        members = [r for r in results if r.scenario == scenario]
        if not members:
            ax.text(0.5, 0.5, "no episodes", ha="center", transform=ax.transAxes)
            continue
        err = np.concatenate([np.abs(r.predicted - r.recorded) for r in members]) / _span()
        data = [err[..., i][np.isfinite(err[..., i])] for i in range(len(DOFS))]
        violins = ax.violinplot(data, showextrema=False)
        for body, dof in zip(violins["bodies"], DOFS, strict=True):
            body.set_facecolor(DOF_COLOURS[dof.name])
            body.set_alpha(0.5)
        boxes = ax.boxplot(data, widths=0.08, showfliers=False, patch_artist=True)
        for box, median, dof in zip(boxes["boxes"], boxes["medians"], DOFS, strict=True):
            box.set_facecolor("white")
            median.set_color(DOF_COLOURS[dof.name])
    for ax in axes:
        ax.set_xlim(0.4, len(DOFS) + 0.6)
        ax.set_xticks(range(1, len(DOFS) + 1), [d.label for d in DOFS], fontsize=8)
    axes[0].set_ylabel("Action error")
    fig.tight_layout()
    caption_figure(fig, caption)
    for suffix in (".png", ".pdf"):
        fig.savefig(path.with_suffix(suffix), dpi=300)
    plt.close(fig)


def plot_per_horizon(rows: list[dict], path: Path, caption: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    for dof in DOFS:
        points = sorted(
            (int(r["horizon"]), r["mean"])
            for r in rows
            if r["group"] == "all" and r["dof"] == dof.name and r["horizon"] != "all"
        )
        ax.plot(*zip(*points, strict=True), "o-", color=DOF_COLOURS[dof.name], label=dof.label)
    ax.set_xlabel("executed step h")
    ax.set_ylabel("mean normalized |error|")
    ax.legend(fontsize=8)
    fig.tight_layout()
    caption_figure(fig, caption)
    fig.savefig(path, dpi=150)
    plt.close(fig)


def _examples(results: list[EpisodeErrors]) -> list[EpisodeErrors]:
    """One episode per scenario first, then the next ones, up to EXAMPLE_EPISODES."""
    scenarios = [r.scenario for r in results]
    firsts = [scenarios.index(s) for s in SCENARIOS if s in scenarios]
    order = firsts + [i for i in range(len(results)) if i not in firsts]
    return [results[i] for i in order[:EXAMPLE_EPISODES]]


def plot_examples(results: list[EpisodeErrors], path: Path, caption: str = "") -> None:
    """Recorded references and the first executed prediction (h = 0), for the example
    episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = _examples(results)
    fig, axes = plt.subplots(
        len(DOFS), len(shown), figsize=(4 * len(shown), 6), squeeze=False, sharex="col"
    )
    for col, r in enumerate(shown):
        axes[0, col].set_title(f"episode {r.episode}: {r.scenario}, {r.object}", fontsize=9)
        for row, dof in enumerate(DOFS):
            ax = axes[row, col]
            ax.plot(r.steps, r.recorded[:, 0, row], color="black", label="recorded")
            ax.plot(r.steps, r.predicted[:, 0, row], color=DOF_COLOURS[dof.name], label="predicted")
            ax.set_ylim(dof.low - 0.05 * dof.span, dof.high + 0.05 * dof.span)
            ax.set_ylabel(dof.label, fontsize=8)
        axes[-1, col].set_xlabel("step")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    caption_figure(fig, caption)
    fig.savefig(path, dpi=150)
    plt.close(fig)


def validate(
    checkpoint: str | Path,
    dataset: str | Path,
    out_dir: str | Path,
    episodes: str = "val",
    seed: int = 0,
    device: str = "auto",
    batch_size: int = 64,
) -> dict:
    """Score a checkpoint on a store's episodes; writes figures, CSV and JSON into `out_dir`."""
    import torch

    from .data.windows import dataset_fingerprint, episode_identities
    from .policy.checkpoint import load_policy, read_metadata

    dev = resolve_device(device)
    meta = read_metadata(checkpoint)
    policy = load_policy(checkpoint, str(dev))
    store = DatasetStore(dataset)
    identities = episode_identities(store)
    chosen, train_episodes = select_episodes(episodes, checkpoint, store, identities)
    if train_episodes:
        recorded = [
            np.concatenate(list(store.episode(e, ACTION_KEYS).values()), 1) for e in train_episodes
        ]
        baseline = np.concatenate(recorded).mean(0)
    else:  # no split known: the middle of the normalizer's range (of the device's, for offsets)
        baseline = np.add(policy.normalizer.action.low, policy.normalizer.action.high) / 2
        if policy.config.relative_hand_action:
            baseline[DOFS.index(HAND)] = (HAND.low + HAND.high) / 2

    generator = torch.Generator(dev).manual_seed(seed)
    results = []
    for e in chosen:
        steps, predicted, recorded = predict_episode(policy, store, e, generator, dev, batch_size)
        label = store.labels[e]
        results.append(
            EpisodeErrors(
                e,
                store.scenarios[e],
                str(label.get("object", "?")),
                steps,
                predicted,
                recorded,
                baseline,
            )
        )
    results = [r for r in results if len(r.predicted)]
    if not results:
        raise HannesError("no selected episode is long enough for one observation window")

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = error_table(results)
    with open(out / "errors.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    report = {
        "checkpoint": str(checkpoint),
        "dataset": str(dataset),
        "dataset_matches_checkpoint": meta.get("dataset_fingerprint")
        == dataset_fingerprint(identities),
        "episodes": chosen,
        "seed": seed,
        "normalized_by": {d.name: d.span for d in DOFS},
        "baseline_action": dict(zip([d.name for d in DOFS], baseline.tolist(), strict=True)),
        "rows": rows,
    }
    caption = f"{policy_label(str(checkpoint))}; {machine_label()}"
    if policy.config.reads_gravity and GRAVITY_KEY in store.optional_keys:
        gravity = {
            r.episode: predict_gravity(policy, store, r.episode, dev, batch_size) for r in results
        }
        constant = mean_direction(store, train_episodes or chosen)
        report["gravity_error_deg"] = gravity_table(results, gravity, constant)
        report["gravity_reader"] = GRAVITY_READERS[policy.roll_estimator is not None]
        plot_gravity(results, gravity, out / "camera_gravity.png", caption)
    (out / "errors.json").write_text(json.dumps(report, indent=2))
    plot_error_distributions(results, out / "error_distributions", caption)
    plot_per_horizon(rows, out / "error_per_horizon.png", caption)
    plot_examples(results, out / "predicted_vs_recorded.png", caption)
    return report


def format_summary(report: dict) -> str:
    """One line per DoF: policy vs constant baseline over all executed steps and episodes."""
    lines = [
        f"{'DoF':<10} {'n':>7} {'mean':>7} {'median':>7} {'p90':>7} {'max':>7} {'baseline':>9}"
    ]
    for r in report["rows"]:
        if r["group"] == "all" and r["horizon"] == "all":
            lines.append(
                f"{r['dof']:<10} {r['n']:>7} {r['mean']:>7.3f} {r['median']:>7.3f} "
                f"{r['p90']:>7.3f} {r['max']:>7.3f} {r['baseline_mean']:>9.3f}"
            )
    if "gravity_error_deg" in report:
        g = report["gravity_error_deg"]["all"]
        lines.append(
            f"camera gravity read from the frames: mean {g['mean']:.1f} deg, p90 {g['p90']:.1f} "
            f"deg over {g['frames']} frames (one constant direction: {g['constant_mean']:.1f} deg)"
        )
    return "\n".join(lines)
