"""The Hannes prosthesis as the rest of the project sees it: the single source of device facts.

Degrees of freedom, their units, bounds and control types, the control rate, the palm camera's
geometry and pipeline, and the authors' teleoperation key map all live here; every other module
imports them instead of repeating a number. Values come from the paper (Sec. III-A) and from the
authors' code (hsp-iit/HannesImitation: `main.py`, `processes/frame_capture.py`,
`merge_demonstrations.py`); where a value is an assumption it says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class ControlType(str, Enum):
    """How a DoF is commanded: to a set-point (position) or with a speed (velocity)."""

    POSITION = "position"
    VELOCITY = "velocity"


@dataclass(frozen=True)
class DoF:
    """One degree of freedom of the hand, in the device's own units."""

    name: str  # the authors' key: references/<name>, joints/<name>/position
    label: str  # the paper's name, used in tables and figures
    low: float
    high: float
    control: ControlType
    has_encoder: bool
    meaning: str  # what the bounds mean physically
    unit: str = "units"

    @property
    def span(self) -> float:
        """Width of the command range; offline errors are normalized by it (100, 100, 60)."""
        return self.high - self.low

    @property
    def action_key(self) -> str:
        """Array of the commanded reference in a dataset store."""
        return f"ref_move_{self.name}"

    @property
    def encoder_key(self) -> str | None:
        """Array of the measured encoder in a dataset store (None: the DoF has no encoder)."""
        return f"mes_{self.name}" if self.has_encoder else None

    @property
    def raw_reference_key(self) -> str:
        """Array of the commanded reference in a raw recording."""
        return f"references/{self.name}"

    @property
    def raw_encoder_key(self) -> str | None:
        """Array of the encoder position in a raw recording."""
        return f"joints/{self.name}/position" if self.has_encoder else None


HAND = DoF(
    name="hand",
    label="Hand O/C",
    low=0.0,
    high=100.0,
    control=ControlType.POSITION,
    has_encoder=True,
    meaning="0 = fully open, 100 = fully closed",
)
WRIST_FE = DoF(
    name="wrist_FE",
    label="Wrist F/E",
    low=0.0,
    high=100.0,
    control=ControlType.POSITION,
    has_encoder=True,
    meaning="0 = full flexion, 100 = full extension",
)
WRIST_PS = DoF(
    name="wrist_PS",
    label="Wrist P/S",
    low=-30.0,
    high=30.0,
    control=ControlType.VELOCITY,
    has_encoder=False,
    meaning="-30 = outward rotation (supination), +30 = inward rotation (pronation)",
)

#: Action order everywhere (dataset, policy output, commands): [hand, wrist_FE, wrist_PS].
DOFS: tuple[DoF, ...] = (HAND, WRIST_FE, WRIST_PS)
#: The DoFs whose encoders are observed by the policy, in observation order.
ENCODED_DOFS: tuple[DoF, ...] = tuple(d for d in DOFS if d.has_encoder)

# Joint models: how device units map to joint motion. The F/E map is the authors' group's
# (byogg); the others are assumptions of this project, used by the simulation.
#: Wrist F/E angle at 0 and 100 units, degrees (negative = flexion, towards the palm).
WRIST_FE_DEG_AT_0, WRIST_FE_DEG_AT_100 = -49.0, 33.0
#: Wrist P/S joint range, degrees (positive = pronation = inward). Assumption.
WRIST_PS_RANGE_DEG = (-90.0, 90.0)
#: P/S speed per velocity unit: |30| units -> 90 deg/s. Assumption.
WRIST_PS_DEG_PER_S_PER_UNIT = 3.0
#: How fast the position-controlled motors follow a set-point, units/s: the hand opens or
#: closes fully in 1 s, F/E crosses its range in 1 s. Assumptions.
HAND_UNITS_PER_S = 100.0
WRIST_FE_UNITS_PER_S = 100.0


def wrist_fe_deg(units: float) -> float:
    """Wrist F/E joint angle in degrees for a position in device units."""
    return WRIST_FE_DEG_AT_0 + (WRIST_FE_DEG_AT_100 - WRIST_FE_DEG_AT_0) * units / WRIST_FE.span


def wrist_fe_units(deg: float) -> float:
    """Inverse of `wrist_fe_deg`."""
    return (deg - WRIST_FE_DEG_AT_0) * WRIST_FE.span / (WRIST_FE_DEG_AT_100 - WRIST_FE_DEG_AT_0)


#: Control loop rate of the authors' deployment; also the camera's nominal frame rate.
CONTROL_RATE_HZ = 20.0
CONTROL_PERIOD_S = 1.0 / CONTROL_RATE_HZ


def wrist_ps_turn_deg(velocity_units, seconds=CONTROL_PERIOD_S):
    """How far (degrees) P/S turns commanded at `velocity_units` for `seconds`, end stops aside:
    one step of dead reckoning, the only way to know a wrist with no encoder has turned."""
    return velocity_units * WRIST_PS_DEG_PER_S_PER_UNIT * seconds


def wrist_ps_after(angle_deg: float, velocity_units: float, seconds: float = CONTROL_PERIOD_S):
    """The P/S angle (degrees) after commanding `velocity_units` for `seconds` from
    `angle_deg`, stopped at the joint's range: how a command turns a wrist with no encoder."""
    low, high = WRIST_PS_RANGE_DEG
    return min(max(angle_deg + wrist_ps_turn_deg(velocity_units, seconds), low), high)


class ChannelOrder(str, Enum):
    BGR = "BGR"
    RGB = "RGB"


@dataclass(frozen=True)
class CameraSpec:
    """The palm camera and the pipeline from its raw frames to the policy's input.

    Raw frames arrive upside down and in BGR; the pipeline resizes by ``scale`` (area
    interpolation), converts BGR to RGB and rotates by 180 degrees, in that order, identically
    at merge time and at deployment (`merge_demonstrations.py` of hsp-iit/HannesImitation).
    """

    raw_width: int = 640
    raw_height: int = 480
    raw_channel_order: ChannelOrder = ChannelOrder.BGR
    policy_width: int = 128
    policy_height: int = 96
    policy_channel_order: ChannelOrder = ChannelOrder.RGB
    scale: float = 0.2
    rotation_deg: int = 180
    nominal_fps: float = CONTROL_RATE_HZ
    # Intrinsics at 640x480: the group's calibration of this camera model (`main.py` of
    # hsp-iit/HannesImitation).
    fx: float = 609.64
    fy: float = 608.78
    cx: float = 323.70
    cy: float = 247.62
    # OpenCV capture settings of the authors' deployment, asserted after setting.
    opencv_device_index: int = 4
    auto_exposure: int = 1  # V4L2: 1 = manual exposure
    exposure: int = 500  # gives ~20 fps (300/400/500 -> 30/25/20 fps)
    gain: int = 100

    @property
    def raw_shape(self) -> tuple[int, int, int]:
        """(H, W, C) of a raw frame."""
        return (self.raw_height, self.raw_width, 3)

    @property
    def policy_shape(self) -> tuple[int, int, int]:
        """(H, W, C) of a stored / policy frame."""
        return (self.policy_height, self.policy_width, 3)


CAMERA = CameraSpec()


class KeyAction(str, Enum):
    """What a teleop key does to its DoF."""

    STEP = "step"  # each press (or OS auto-repeat) moves the position set-point by `value`
    HOLD_VELOCITY = "hold_velocity"  # press sets velocity `value`, release sets 0


@dataclass(frozen=True)
class KeyBinding:
    key: str
    dof: DoF
    action: KeyAction
    value: float
    description: str


#: The authors' keyboard map (pynput), `main.py` of hsp-iit/HannesImitation.
TELEOP_KEYS: dict[str, KeyBinding] = {
    b.key: b
    for b in (
        KeyBinding("q", HAND, KeyAction.STEP, +3.0, "close hand"),
        KeyBinding("w", HAND, KeyAction.STEP, -3.0, "open hand"),
        # The authors' comments call `a` extend and `s` flex, while the paper's units put full
        # flexion at 0; the bindings keep the authors' signs and describe the direction in units.
        KeyBinding("a", WRIST_FE, KeyAction.STEP, -3.0, "wrist F/E -3 (towards 0)"),
        KeyBinding("s", WRIST_FE, KeyAction.STEP, +3.0, "wrist F/E +3 (towards 100)"),
        KeyBinding("z", WRIST_PS, KeyAction.HOLD_VELOCITY, +30.0, "pronate (inward) while held"),
        KeyBinding("x", WRIST_PS, KeyAction.HOLD_VELOCITY, -30.0, "supinate (outward) while held"),
    )
}
#: Starts one trial in the authors' deployment script.
TRIAL_START_KEY = "enter"
