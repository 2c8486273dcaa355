"""docs/images/perturbation.png: a recovery demonstration of `hannes sim collect --perturb-*`
(with `--turn-stall`, docs/images/turn_stall.png: one of `--turn-stall`, the expert looking
before it turns as in the recipe's `--turn-lead 1.8`).

Top: palm frames before, during and after the wrist's disturbance. Bottom: the P/S command the
hand executed against the one the store records (the expert's); the F/E encoder against the
recorded F/E command; the hand's executed and recorded commands and its encoder. Inside the
shaded windows the wrist is driven off course and the hand is kept open; the recorded commands
are the expert's throughout, which is what the policy learns from.

    .venv/bin/python benchmarks/figure_perturbation.py --out docs/images/perturbation.png
    .venv/bin/python benchmarks/figure_perturbation.py --turn-stall --scenario handover \
        --object 035_power_drill --index 2 --out docs/images/turn_stall.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hannes_imitation.device import CONTROL_PERIOD_S
from hannes_imitation.sim.collect import run_demo
from hannes_imitation.sim.perturbation import HandDelay, TurnStall, WristWindow, executed

FRAME_OFFSETS_S = (-0.3, 0.0, 0.25, 0.5, 0.8, 1.2)  # palm frames around the window's start
STALL_LEAD_S = 1.8  # the recipe's turn lead, for a stall demonstration


def _described(perturbation) -> str:
    if isinstance(perturbation, TurnStall):
        return f"P/S held still {perturbation.duration_s:.2f} s"
    if isinstance(perturbation, HandDelay):
        return f"hand kept open {perturbation.delay_s:.2f} s"
    return (
        f"P/S {perturbation.ps:+.0f} and F/E {perturbation.fe_offset:+.1f} units for "
        f"{perturbation.duration_s:.2f} s"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="table")
    parser.add_argument("--object", default="004_sugar_box")
    parser.add_argument("--index", type=int, default=0)
    parser.add_argument("--turn-stall", action="store_true", help="a stall of the turn instead")
    parser.add_argument("--out", type=Path, default=Path("docs/images/perturbation.png"))
    args = parser.parse_args()

    scene = (args.scenario, args.object, args.index)
    if args.turn_stall:
        demo = run_demo(*scene, perturb_wrist=1.0, turn_lead_s=STALL_LEAD_S, turn_stall=1.0)
    else:
        demo = run_demo(*scene, perturb_wrist=1.0, perturb_hand=1.0)
    windows = [p for p in demo.perturbations if isinstance(p, WristWindow)]
    hand_delays = [p for p in demo.perturbations if isinstance(p, HandDelay)]
    centre = windows[-1]  # the stall where there is one, else the wrist's disturbance
    time = np.arange(len(demo.actions)) * CONTROL_PERIOD_S
    sent = np.stack(
        [executed(demo.perturbations, t, a) for t, a in zip(time, demo.actions, strict=True)]
    )

    figure = plt.figure(figsize=(13, 6.2))
    grid = figure.add_gridspec(2, len(FRAME_OFFSETS_S), height_ratios=[1, 1.3])
    for column, offset in enumerate(FRAME_OFFSETS_S):
        step = int(np.clip(round((centre.start_s + offset) / CONTROL_PERIOD_S), 0, len(time) - 1))
        axis = figure.add_subplot(grid[0, column])
        axis.imshow(demo.images[step])
        axis.set_title(f"{time[step]:.2f} s", fontsize=9)
        axis.axis("off")
    ps_axis, fe_axis, hand_axis = (figure.add_subplot(grid[1, 2 * k : 2 * k + 2]) for k in range(3))
    ps_axis.step(time, sent[:, 2], where="post", label="executed")
    ps_axis.step(time, demo.actions[:, 2], where="post", label="recorded (expert)", ls="--")
    ps_axis.set(xlabel="time (s)", ylabel="P/S velocity (units)", title="wrist P/S")
    fe_axis.plot(time, demo.encoders[:, 1], label="encoder")
    fe_axis.plot(time, demo.actions[:, 1], ls="--", label="recorded (expert)")
    fe_axis.set(xlabel="time (s)", ylabel="F/E (units)", title="wrist F/E")
    for axis in (ps_axis, fe_axis):
        for window in windows:
            axis.axvspan(
                window.start_s, window.start_s + window.duration_s, color="orange", alpha=0.25
            )
    hand_axis.plot(time, sent[:, 0], label="executed")
    hand_axis.plot(time, demo.actions[:, 0], ls="--", label="recorded (expert)")
    hand_axis.plot(time, demo.encoders[:, 0], label="encoder", alpha=0.7)
    for hand in hand_delays:
        hand_axis.axvspan(hand.release_s - hand.delay_s, hand.release_s, color="orange", alpha=0.25)
    hand_axis.set(xlabel="time (s)", ylabel="hand (units, 0 = open)", title="hand")
    for axis in (ps_axis, fe_axis, hand_axis):
        axis.legend(fontsize=8)
    figure.suptitle(
        f"{args.scenario} {args.object} #{args.index}: "
        f"{', '.join(map(_described, demo.perturbations))} (shaded); "
        f"expert {'succeeded' if demo.success else 'failed'}",
        fontsize=10,
    )
    figure.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.out, dpi=110)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
