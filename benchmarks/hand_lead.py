"""How far the policy's hand actions lead the hand's encoder while the hand closes, against the
expert's commands in the demonstrations, from recorded `hannes eval` trials.

Every chunk the policy predicts starts near the hand's encoder reading and ramps from there. A
closure the policy is sure of leads the encoder as the expert's commands do (the motor lags
the command); a hesitant one keeps the hand near where it is, and each re-plan, anchored at
the lagging encoder, gives back what the last one gained (finding 38). Counted where the
encoder reads `CLOSING_UNITS` (between open and a fist), per recorded group:

    .venv/bin/python benchmarks/hand_lead.py --out docs/images/hand_lead_v28.png \\
        --store runs/reproduce-v28/dataset.zarr \\
        mug=runs/reproduce-v28/policy_mug_recorded apple=runs/reproduce-v28/policy_apple_recorded

Each folder is a `hannes eval` output recorded with its trial store (no `--no-record`).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from failure_modes import report_parser, save_figure, write_report

from hannes_imitation.control.trial_store import read_trials
from hannes_imitation.data.store import DatasetStore

CLOSING_UNITS = (5.0, 60.0)  # hand encoder between these: the closure is under way
LATER_STEPS = 3  # the chunk's fourth action: the last one the paper's Ta = 4 executes


def closing(encoder: np.ndarray) -> np.ndarray:
    return (encoder >= CLOSING_UNITS[0]) & (encoder <= CLOSING_UNITS[1])


def policy_leads(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """(first action - encoder, fourth action - encoder) of every chunk asked for while the
    hand was closing: the encoder read at the chunk's observation time."""
    first, later = [], []
    for trial in read_trials(folder / "trials.zarr"):
        a = trial.arrays
        ticks = np.searchsorted(a["time"], a["chunk_observation_time"]).clip(0, len(a["time"]) - 1)
        encoder = a["encoders"][ticks, 0]
        keep = closing(encoder)
        first.append(a["chunk_actions"][keep, 0, 0] - encoder[keep])
        later.append(a["chunk_actions"][keep, LATER_STEPS, 0] - encoder[keep])
    return np.concatenate(first), np.concatenate(later)


def expert_leads(store_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(command - encoder now, command `LATER_STEPS` later - encoder now) over a store's
    demonstrations, where the hand was closing."""
    store = DatasetStore(store_path)
    first, later = [], []
    for episode in range(store.n_episodes):
        arrays = store.episode(episode, ("ref_move_hand", "mes_hand"))
        command, encoder = arrays["ref_move_hand"].ravel(), arrays["mes_hand"].ravel()
        keep = closing(encoder)
        first.append(command[keep] - encoder[keep])
        shifted = keep[:-LATER_STEPS]
        later.append(command[LATER_STEPS:][shifted] - encoder[:-LATER_STEPS][shifted])
    return np.concatenate(first), np.concatenate(later)


def table(rows) -> str:
    lines = [
        f"Hand action minus hand encoder (units) where the encoder reads {CLOSING_UNITS[0]:.0f}-"
        f"{CLOSING_UNITS[1]:.0f}: the policy's chunks (first and fourth action) and the expert's "
        f"commands (now and {LATER_STEPS} steps later).",
        "",
        "| group | samples | first: mean | first: median | fourth: mean | fourth: median |",
        "|---|---|---|---|---|---|",
    ]
    for name, (first, later) in rows:
        lines.append(
            f"| {name} | {len(first)} | {first.mean():+.1f} | {np.median(first):+.1f} | "
            f"{later.mean():+.1f} | {np.median(later):+.1f} |"
        )
    return "\n".join(lines) + "\n"


def figure(rows, out: Path, title: str) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharey=True)
    bins = np.linspace(-30, 50, 41)
    for ax, index, label in ((axes[0], 0, "first action"), (axes[1], 1, "fourth action")):
        for name, leads in rows:
            ax.hist(leads[index], bins=bins, density=True, histtype="step", lw=1.5, label=name)
        ax.axvline(0, color="black", lw=0.8)
        ax.set_xlabel(f"hand action minus hand encoder, {label} (units)")
    axes[0].set_ylabel("density")
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    save_figure(fig, out)


def main() -> None:
    parser = report_parser(
        __doc__,
        "groups",
        "NAME=EVAL_FOLDER (recorded: trials.zarr inside)",
        "How far the hand's actions lead its encoder while it closes",
    )
    parser.add_argument("--store", type=Path, help="a demonstration store: the expert's row")
    args = parser.parse_args()
    rows = [
        (name, policy_leads(Path(folder)))
        for name, _, folder in (g.partition("=") for g in args.groups)
    ]
    if args.store:
        rows.append(("expert (demonstrations)", expert_leads(args.store)))
    figure(rows, args.out, args.title)
    write_report(table(rows), args.table)


if __name__ == "__main__":
    main()
