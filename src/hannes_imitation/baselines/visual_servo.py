"""The segmentation-based visual-servo wrist controller of Vasile et al. (arXiv 2502.17265), the
baseline of the paper's Table IV, as a `Policy`.

Three phases, as on the real hand (Vasile et al., ICRA 2025, arXiv 2502.17265):

1. **Transport** (`TRACK`): every 50 ms the segmenter labels the palm frame; the tracker keeps
   one connected segment (the one that continues the previous track, the biggest and most
   central at first); an image-based law turns the wrist so that the segment's centroid sits on
   the principal point. The palm camera looks out of the palm, so P/S *pans* the image (the
   scene moves along u) and F/E *tilts* it (the scene moves along v); neither rolls it, so the
   segment's orientation cannot be servoed and only its centroid is. The law is the authors'
   ``IBVSFEPropPS``: IBVS on F/E (one row of the point interaction matrix), proportional on P/S,
   each with a gain, a dead-band and a saturation. F/E is a position DoF: its rate is
   integrated into a reference that starts from the encoder and never runs more than
   `fe_lead_units` ahead of it. A segment that fills more than `servo_max_area` of the frame
   (the last centimetres) is too close to centre on: the wrist holds.
2. **Rotation** (`ROTATE`): on the user's trigger (`PolicyObservation.trigger`, the paper's EMG
   event) the servo stops and the wrist goes to the preset of the grasp type voted by the tracked
   segment's pixels over the last frames (`segmentation.TOP` / `SIDE`). Top: full pronation
   (the P/S limit). Side: P/S stays where the servo left it, facing the object. F/E holds its
   servoed reference in both. The device has no P/S encoder, so the policy bounds the P/S angle
   from its own commands (set membership: an interval that starts as the whole range, moves with
   every commanded velocity and is clipped by the joint limits) and pronates until the lower
   bound reaches the limit: always far enough, at most one range-crossing long (2 s).
3. **Hold** (`HOLD`): the wrist holds; `settled` becomes True and the user closes the hand
   (`controls_hand = False`: the hand value of every action is the hand encoder's).

`load_visual_servo(path)` builds it from a segmenter checkpoint; `GroundTruthSegmenter(sim)`
replaces the network by the simulation's true masks (for measuring the servo alone);
`TrialScorer` scores a simulated trial the paper's way for this method (`hannes eval --policy
visual-servo:DIR`, or `visual-servo:ground-truth` to measure the servo alone).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from ..control.interfaces import ActionChunk, PolicyObservation
from ..device import (
    CAMERA,
    CONTROL_PERIOD_S,
    HAND,
    WRIST_FE,
    WRIST_PS,
    WRIST_PS_DEG_PER_S_PER_UNIT,
    WRIST_PS_RANGE_DEG,
    wrist_fe_units,
    wrist_ps_after,
)
from ..errors import HannesError
from ..sim.env import CLOSING_UNITS, WRIST_TOLERANCE_DEG
from .segmentation import BACKGROUND, KIND_CLASS, SIDE, TOP, load_segmenter

TRACK, ROTATE, HOLD = "track", "rotate", "hold"
#: Grasp-type names, by segmenter class.
KIND_NAME = {TOP: "top", SIDE: "side"}

#: How the palm camera's image moves when the wrist turns (the camera looks out of the palm,
#: image up towards the fingers): pronation (+P/S) moves the scene towards -u, F/E towards 100
#: units moves it towards +v, both about 1 pixel per pixel-equivalent angle (pure rotation).
#: Measured in the simulation (tests/test_visual_servo.py checks them against it).
PS_IMAGE_SIGN = -1.0
FE_IMAGE_SIGN = +1.0
#: F/E device units per degree of joint angle (the map is affine).
FE_UNITS_PER_DEG = wrist_fe_units(1.0) - wrist_fe_units(0.0)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the upright policy frame, scaled from the 640x480 calibration."""

    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def for_frame(
        cls, width: int = CAMERA.policy_width, height: int = CAMERA.policy_height
    ) -> Intrinsics:
        sx, sy = width / CAMERA.raw_width, height / CAMERA.raw_height
        # pixel indices: the centre of pixel i is at continuous coordinate i + 0.5
        return cls(CAMERA.fx * sx, CAMERA.fy * sy, CAMERA.cx * sx - 0.5, CAMERA.cy * sy - 0.5)

    def normalized(self, u: float, v: float) -> tuple[float, float]:
        """Pixel -> normalized image coordinates (x, y) = tangents of the angles off the axis."""
        return (u - self.cx) / self.fx, (v - self.cy) / self.fy

    def pixel(self, x: float, y: float) -> tuple[float, float]:
        return self.cx + self.fx * x, self.cy + self.fy * y


@dataclass(frozen=True)
class ServoConfig:
    """Gains, limits and thresholds of the baseline (the authors' values are unknown,
    the servo's paper does not give them; these were tuned in the simulation)."""

    gain_ps: float = 4.0  # 1/s: P/S angular rate per unit of angular error (proportional)
    gain_fe: float = 4.0  # 1/s: decay rate of the vertical feature error (IBVS)
    dead_band_deg: float = 1.5  # no motion on an axis whose error is smaller
    max_ps_units: float = WRIST_PS.high  # P/S velocity saturation (device units)
    max_fe_units_per_s: float = 60.0  # F/E reference rate saturation
    fe_lead_units: float = 8.0  # the F/E reference stays this close to the encoder
    min_area: float = 0.002  # segments smaller than this share of the frame are noise
    servo_max_area: float = 0.5  # bigger segments are too close to centre on: hold
    track_gate: float = 0.25  # a new segment continues the track within this share of the width
    lost_frames: int = 10  # after this many frames without the track, acquire afresh
    vote_frames: int = 20  # the grasp type is voted over the last this many tracked frames
    rotation_margin_s: float = 0.2  # keep pronating this long after the bound says "there"
    top_ps_deg: float = WRIST_PS_RANGE_DEG[1]  # the top preset: full pronation


# -- segments and tracking ---------------------------------------------------------------------
@dataclass(frozen=True)
class Segment:
    """One connected object segment of a frame."""

    mask: np.ndarray  # (H, W) bool
    area: float  # share of the frame
    centroid: tuple[float, float]  # (u, v) pixels
    top_share: float  # share of its pixels labelled top-grasp (the rest: side-grasp)

    @property
    def shape_axes(self) -> tuple[float, float]:
        """Elongation (major / minor spread, 1 = round) and the major axis's angle (deg, image
        x towards y, 0..180): reported, not used by the law (no DoF rolls the image)."""
        vs, us = np.nonzero(self.mask)
        if len(us) < 3:
            return 1.0, 0.0
        values, vectors = np.linalg.eigh(np.cov(np.stack([us, vs]).astype(float)))
        major = vectors[:, 1]
        elongation = float(np.sqrt(values[1] / max(values[0], 1e-9)))
        return elongation, float(np.degrees(np.arctan2(major[1], major[0])) % 180.0)


def segments(labels: np.ndarray, min_area: float) -> list[Segment]:
    """The connected object segments (8-connectivity) of a label image, biggest first."""
    objects = (labels != BACKGROUND).astype(np.uint8)
    n, components, stats, centroids = cv2.connectedComponentsWithStats(objects, connectivity=8)
    found = []
    min_pixels = max(1, min_area * labels.size)
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < min_pixels:
            continue
        mask = components == i
        top = np.count_nonzero(labels[mask] == TOP)
        found.append(
            Segment(
                mask,
                float(stats[i, cv2.CC_STAT_AREA] / labels.size),
                (float(centroids[i, 0]), float(centroids[i, 1])),
                top / float(stats[i, cv2.CC_STAT_AREA]),
            )
        )
    return sorted(found, key=lambda s: -s.area)


class SegmentTracker:
    """Keeps one segment across frames: the one overlapping the last tracked segment most (or,
    when none overlaps, the nearest within a gate); at first, and after the track has been lost
    for `lost_frames`, the biggest segment weighted by closeness to the image centre (the user
    aims the hand at the object)."""

    def __init__(self, config: ServoConfig):
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.last: Segment | None = None
        self.missing = 0

    def update(self, labels: np.ndarray) -> Segment | None:
        c = self.config
        found = segments(labels, c.min_area)
        h, w = labels.shape
        chosen = None
        if found and self.last is not None:
            overlaps = [np.count_nonzero(s.mask & self.last.mask) for s in found]
            if max(overlaps) > 0:
                chosen = found[int(np.argmax(overlaps))]
            else:
                lu, lv = self.last.centroid
                distance = [np.hypot(s.centroid[0] - lu, s.centroid[1] - lv) for s in found]
                if min(distance) <= c.track_gate * w:
                    chosen = found[int(np.argmin(distance))]
        elif found:
            sigma = w / 3.0

            def score(s: Segment) -> float:
                d2 = (s.centroid[0] - w / 2) ** 2 + (s.centroid[1] - h / 2) ** 2
                return s.area * np.exp(-d2 / (2 * sigma**2))

            chosen = max(found, key=score)
        if chosen is None:
            self.missing += 1
            if self.missing >= c.lost_frames:
                self.last = None
            return None
        self.last, self.missing = chosen, 0
        return chosen


# -- the law -----------------------------------------------------------------------------------
def servo_rates(x: float, y: float, config: ServoConfig = ServoConfig()) -> tuple[float, float]:
    """Wrist command for a target at normalized image coordinates (x, y): (P/S velocity in
    device units, F/E reference rate in units/s). Zero on an axis inside the dead-band."""
    ex, ey = np.degrees(np.arctan(x)), np.degrees(np.arctan(y))
    ps = fe = 0.0
    if abs(ex) > config.dead_band_deg:  # proportional on P/S
        ps_deg_s = -PS_IMAGE_SIGN * config.gain_ps * ex
        ps = float(
            np.clip(
                ps_deg_s / WRIST_PS_DEG_PER_S_PER_UNIT, -config.max_ps_units, config.max_ps_units
            )
        )
    if abs(ey) > config.dead_band_deg:  # IBVS: y' = (1 + y^2) * tilt rate, made y' = -gain * y
        fe_rad_s = -FE_IMAGE_SIGN * config.gain_fe * y / (1.0 + y * y)
        fe = float(
            np.clip(
                np.degrees(fe_rad_s) * FE_UNITS_PER_DEG,
                -config.max_fe_units_per_s,
                config.max_fe_units_per_s,
            )
        )
    return ps, fe


class Labeller(Protocol):
    """Anything that labels a policy frame per pixel with `segmentation.CLASSES`."""

    def labels(self, image: np.ndarray) -> np.ndarray: ...


@dataclass
class Tick:
    """What the policy did at one control tick (kept in `VisualServoPolicy.log`)."""

    time: float
    phase: str
    tracked: bool
    area: float
    centroid: tuple[float, float] | None
    ps: float
    fe_reference: float
    ps_bounds_deg: tuple[float, float]


class VisualServoPolicy:
    """The visual-servo baseline as a `Policy`: one action per 50 ms tick, wrist only."""

    obs_steps = 1
    obs_stride = 1
    action_steps = 1
    controls_hand = False

    def __init__(
        self,
        segmenter: Labeller,
        config: ServoConfig | None = None,
        scorer: TrialScorer | None = None,
    ):
        self.segmenter = segmenter
        self.config = config or ServoConfig()
        self.tracker = SegmentTracker(self.config)
        self.scorer = scorer  # scores a simulated trial as it runs (privileged, never steers)
        self.reset()

    def reset(self) -> None:
        self.tracker.reset()
        if self.scorer is not None:
            self.scorer.reset()
        self.phase = TRACK
        self.fe_reference: float | None = None
        self.ps_bounds = tuple(float(a) for a in WRIST_PS_RANGE_DEG)  # what the P/S angle can be
        self.votes: deque[float] = deque(maxlen=self.config.vote_frames)
        self.decision: str | None = None  # "top", "side", or "none" (nothing tracked)
        self.trigger_time: float | None = None
        self.margin_ticks = 0
        self.last_segment: Segment | None = None
        self.log: list[Tick] = []

    @property
    def settled(self) -> bool:
        """The wrist has reached its grasp preset after the trigger: time to close the hand."""
        return self.phase == HOLD

    def decide(self) -> str:
        """The grasp type the tracked segment voted for (top on a tie); "none" without votes."""
        if not self.votes:
            return "none"
        return "top" if float(np.mean(self.votes)) >= 0.5 else "side"

    def _integrate_ps(self, ps_units: float) -> None:
        self.ps_bounds = tuple(float(wrist_ps_after(b, ps_units)) for b in self.ps_bounds)

    def predict(self, observation: PolicyObservation) -> ActionChunk:
        c = self.config
        image = observation.images[-1]
        hand, fe_encoder = (float(v) for v in observation.encoders[-1])
        if self.fe_reference is None:
            self.fe_reference = fe_encoder
        segment = self.tracker.update(self.segmenter.labels(image))
        self.last_segment = segment
        if observation.trigger and self.phase == TRACK:
            self.phase, self.trigger_time = ROTATE, observation.time
            self.decision = self.decide()
            self.margin_ticks = round(c.rotation_margin_s / CONTROL_PERIOD_S)
        ps = fe_rate = 0.0
        if self.phase == TRACK:
            if segment is not None:
                self.votes.append(segment.top_share)
                if segment.area <= c.servo_max_area:
                    h, w = image.shape[:2]
                    x, y = Intrinsics.for_frame(w, h).normalized(*segment.centroid)
                    ps, fe_rate = servo_rates(x, y, c)
        elif self.phase == ROTATE:
            if self.decision == "top" and self.ps_bounds[0] < c.top_ps_deg - 1e-6:
                ps = c.max_ps_units
            elif self.decision == "top" and self.margin_ticks > 0:
                ps, self.margin_ticks = c.max_ps_units, self.margin_ticks - 1
            else:
                self.phase = HOLD
        if fe_rate:
            reference = self.fe_reference + fe_rate * CONTROL_PERIOD_S
            reference = np.clip(
                reference, fe_encoder - c.fe_lead_units, fe_encoder + c.fe_lead_units
            )
            self.fe_reference = float(np.clip(reference, WRIST_FE.low, WRIST_FE.high))
        self._integrate_ps(ps)
        self.log.append(
            Tick(
                observation.time,
                self.phase,
                segment is not None,
                segment.area if segment is not None else 0.0,
                segment.centroid if segment is not None else None,
                ps,
                self.fe_reference,
                self.ps_bounds,
            )
        )
        if self.scorer is not None:
            self.scorer.observe(self)
        action = np.array([np.clip(hand, HAND.low, HAND.high), self.fe_reference, ps])
        return ActionChunk.held(action, observation.time)

    def trial_report(self, sim=None) -> dict:
        """What `hannes eval` adds to a trial's record: the paper's criterion for this method
        when a scorer watched the trial, else the policy's own account."""
        settled = [t.time for t in self.log if t.phase == HOLD]
        report = {
            "decision": self.decision,
            "trigger_time": self.trigger_time,
            "settled_at": settled[0] if settled else None,
            "tracked_share": float(np.mean([t.tracked for t in self.log])) if self.log else 0.0,
        }
        if self.scorer is not None:
            report.update(self.scorer.result())
        return report


def load_visual_servo(
    segmenter_path: str | Path | None,
    config: ServoConfig | None = None,
    device: str = "cpu",
    sim=None,
) -> VisualServoPolicy:
    """The baseline with the segmenter checkpoint at `segmenter_path` (a folder written by
    `hannes baseline train-segmenter`). Raises `HannesError` if it is missing or not one.
    With `sim` (the trial's `GraspSim`), a `TrialScorer` watches the trial and
    `trial_report()` gives the paper's criterion for this method."""

    if segmenter_path is None or str(segmenter_path) == "":
        raise HannesError(
            "the visual-servo baseline needs a segmenter checkpoint (visual-servo:DIR); train "
            "one with `hannes baseline train-segmenter --out DIR`"
        )
    segmenter = _cached_segmenter(str(Path(segmenter_path).resolve()), device)
    return VisualServoPolicy(segmenter, config, TrialScorer(sim) if sim is not None else None)


_SEGMENTERS: dict[tuple[str, str], object] = {}


def _cached_segmenter(path: str, device: str):
    """One loaded network per checkpoint and process: trials reuse it (it holds no state)."""
    if (path, device) not in _SEGMENTERS:
        _SEGMENTERS[path, device] = load_segmenter(path, device=device)
    return _SEGMENTERS[path, device]


# -- the simulation: true masks, scoring, one trial ----------------------------------------------
class GroundTruthSegmenter:
    """The simulation's true object mask, labelled with the plan's grasp type: the servo with a
    perfect segmenter. It renders the state the simulation is in when called, i.e. the state
    the frame shows as long as it is called before the next `step`."""

    def __init__(self, sim):
        self.sim = sim

    def labels(self, image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        mask = self.sim.object_mask(width=w, height=h)
        return np.where(mask, KIND_CLASS[self.sim.plan.kind], BACKGROUND).astype(np.uint8)


#: The paper's criterion for this method (Sec. IV-D), made measurable in the simulation.
TRACKED_CORRECT_PRECISION = 0.5  # a tracked segment is the object if half its pixels are
TRACKING_SHARE = 0.8  # tracking is correct if this share of the tracked frames is the object


@dataclass
class TrialScorer:
    """Scores one simulated trial of the baseline: (i) the segmenter tracked the target, (ii)
    the final wrist configuration is right (grasp type and palm direction), plus the lift.

    Call `observe(policy)` after every `policy.predict` and before the next `sim.step`, then
    `result()`. The wrist is judged when the policy settles or the user starts closing the
    hand, whichever comes first (at the last observed tick if neither happens)."""

    sim: object
    tracked: int = 0
    tracked_correct: int = 0
    approach_frames: int = 0
    in_view: int = 0
    last_tracked_correct: bool = False
    final: dict | None = None
    _last: dict | None = field(default=None, repr=False)

    def reset(self) -> None:
        self.tracked = self.tracked_correct = self.approach_frames = self.in_view = 0
        self.last_tracked_correct, self.final, self._last = False, None, None

    def observe(self, policy: VisualServoPolicy) -> None:
        sim = self.sim
        approaching = policy.trigger_time is None or policy.log[-1].time == policy.trigger_time
        if approaching:  # up to and including the trigger's tick
            true = sim.object_mask(width=CAMERA.policy_width, height=CAMERA.policy_height)
            self.approach_frames += 1
            self.in_view += bool(true.any())
            segment = policy.last_segment
            if segment is not None:
                precision = np.count_nonzero(segment.mask & true) / np.count_nonzero(segment.mask)
                correct = precision >= TRACKED_CORRECT_PRECISION
                self.tracked += 1
                self.tracked_correct += correct
                self.last_tracked_correct = correct
        state = self._wrist_state(policy)
        self._last = state
        closing = sim.hand_setpoint >= CLOSING_UNITS  # the user has started closing the hand
        if (policy.settled or closing) and self.final is None:
            self.final = state

    def _wrist_state(self, policy: VisualServoPolicy) -> dict:
        sim = self.sim
        return {
            "time": float(sim.time),
            "ps_deg": float(np.degrees(sim.ps_angle)),
            "fe_units": float(sim.fe_units()),
            "normal_error_deg": sim.approach_error_deg(),
            "decision": policy.decision,
        }

    def result(self) -> dict:
        sim = self.sim
        final = self.final or self._last or {}
        planned = "side" if sim.plan.kind in ("side", "handle") else "top"
        tracking_ok = (
            self.tracked > 0
            and self.tracked_correct >= TRACKING_SHARE * self.tracked
            and self.last_tracked_correct
        )
        wrist_ok = bool(
            final
            and final.get("decision") == planned
            and final["normal_error_deg"] <= WRIST_TOLERANCE_DEG
        )
        return {
            "scenario": sim.scenario,
            "object": sim.object_name,
            "seed": sim.seed,
            "planned": planned,
            "decision": final.get("decision"),
            "tracked_frames": self.tracked,
            "tracked_correct_share": self.tracked_correct / self.tracked if self.tracked else 0.0,
            "in_view_share": self.in_view / self.approach_frames if self.approach_frames else 0.0,
            "tracking_ok": bool(tracking_ok),
            "normal_error_deg": final.get("normal_error_deg"),
            "ps_deg": final.get("ps_deg"),
            "fe_units": final.get("fe_units"),
            "planned_ps_deg": float(np.degrees(sim.plan.ps_rad)),
            "planned_fe_units": float(wrist_fe_units(np.degrees(sim.plan.fe_rad))),
            "judged_at": final.get("time") if self.final else None,
            "wrist_ok": wrist_ok,
            "success": bool(tracking_ok and wrist_ok),
            "lifted": bool(sim.status.success),
            "success_and_lift": bool(tracking_ok and wrist_ok and sim.status.success),
            "sim_invalid": sim.status.sim_invalid,
        }
