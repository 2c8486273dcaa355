"""The wrist's P/S turn since an episode began, dead-reckoned from the commands it received.

P/S has no encoder, so how far, and which way, the wrist has turned is known only as the sum of
the velocity commands the hand was sent (a policy input with `ps_turn_input`): the controller
sums the commands it sends, and a store's episode gives the same sum from its recorded P/S
actions. Inside a recorded wrist disturbance (the label's `wrist_perturbation`, a recovery
demonstration) the hand received the disturbance's velocity, not the recorded command, so the
sum takes the disturbance's there: a turn the expert did not ask for shows in the input, and the
recorded commands teach the way back (and a stalled turn, received as 0, shows as one left short).
"""

from __future__ import annotations

import numpy as np

from ..device import CONTROL_PERIOD_S, DOFS, WRIST_PS, wrist_ps_turn_deg
from .schema import ACTION_KEYS
from .store import DatasetStore

#: the label key of a recorded wrist disturbance (`sim/perturbation.WristPerturbation` writes it)
DISTURBANCE_LABEL = "wrist_perturbation"
#: the label key of a late one, near the object (`sim/perturbation.LateWristTurn` writes it)
LATE_DISTURBANCE_LABEL = "late_wrist_perturbation"
#: the label key of a stall of the expert's own turn (`sim/perturbation.TurnStall` writes it)
STALL_LABEL = "ps_stall"
PS_ACTION_KEY = ACTION_KEYS[DOFS.index(WRIST_PS)]


def in_disturbance(times_s, start_s: float, duration_s: float):
    """Whether each time lies in the disturbance window [start, start + duration): the one rule
    the simulation executes a disturbance by and a store's reader reads it back with."""
    times_s = np.asarray(times_s)
    return (times_s >= start_s) & (times_s < start_s + duration_s)


def received_ps_commands(recorded: np.ndarray, label: dict) -> np.ndarray:
    """(T,) P/S velocity the hand received at each step: the recorded command, or inside the
    label's disturbance windows (step t at t control periods) the disturbance's velocity."""
    received = np.asarray(recorded, dtype=np.float64).reshape(-1).copy()
    times = np.arange(len(received)) * CONTROL_PERIOD_S
    for key in (DISTURBANCE_LABEL, LATE_DISTURBANCE_LABEL, STALL_LABEL):
        if disturbance := label.get(key):
            window = in_disturbance(times, disturbance["start_s"], disturbance["duration_s"])
            received[window] = disturbance["ps"]
    return received


def turn_before_each_step(received: np.ndarray) -> np.ndarray:
    """(T,) degrees turned before each step's observation: step t has seen steps 0..t-1's
    commands run for a control period each (step 0: none)."""
    turned = np.cumsum(wrist_ps_turn_deg(np.asarray(received, dtype=np.float64)))
    return np.concatenate(([0.0], turned[:-1])) if len(turned) else turned


def episode_ps_turn(store: DatasetStore, episode: int) -> np.ndarray:
    """(T,) float32: each step's dead-reckoned P/S turn since the episode began."""
    recorded = store.episode(episode, (PS_ACTION_KEY,))[PS_ACTION_KEY]
    received = received_ps_commands(recorded, store.labels[episode])
    return turn_before_each_step(received).astype(np.float32)


def turn_balance_weights(store: DatasetStore, windows: np.ndarray, balance: float) -> np.ndarray:
    """(N,) float64 sampling weights of (episode, start) windows: (share of the windows whose
    episode turns the same way)^-balance, by the sign of the episode's whole dead-reckoned turn.
    At 0 every window weighs 1; at 1 supinating and pronating episodes' windows are drawn equally
    often, whatever their counts (the rarer way, a side grasp from a pronated start, is the one
    a learned policy gets wrong)."""
    episodes, episode_of_window = np.unique(windows[:, 0], return_inverse=True)
    supinates = np.array([episode_ps_turn(store, int(e))[-1] < 0 for e in episodes])
    way = supinates[episode_of_window]
    share = np.where(way, way.mean(), 1.0 - way.mean())
    return share**-balance
