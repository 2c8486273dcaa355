"""The real device: the Hannes hand through the authors' `pyHannesAPI`, and the palm camera
through OpenCV with the authors' settings (`main.py` and `processes/frame_capture.py` of
hsp-iit/HannesImitation).

`pyHannesAPI` is private; the adapter uses only the calls the authors' deployment makes, takes
the module by name (so a stand-in module can be tested in its place) and sends integers rounded,
never truncated. Encoder positions come from `hannes_state['joints'][<dof>]['position']`.
"""

from __future__ import annotations

import importlib
import logging
import threading
import time

import numpy as np

from ..device import CAMERA, DOFS, ENCODED_DOFS, HAND, WRIST_FE, WRIST_PS
from ..errors import HannesError
from ..frames import to_policy_frame
from .interfaces import Frame, LinkLost, Prosthesis, ProsthesisState
from .safety import round_half_up
from .session import Device
from .teleop import PynputKeys

log = logging.getLogger(__name__)

HANNES_MODULE = "pyHannesAPI"
DEVICE_NAME = "HANNESFA"
MOVE_CALLS = {HAND.name: "move_hand", WRIST_FE.name: "move_wristFE", WRIST_PS.name: "move_wristPS"}


class HannesProsthesis(Prosthesis):
    """The Hannes hand over its link, in the authors' unity control modality."""

    integer_commands = True

    def __init__(self, module: str = HANNES_MODULE, device_name: str = DEVICE_NAME, clock=None):
        try:
            self._api = importlib.import_module(module)
        except ImportError as exc:
            raise HannesError(
                f"--hand hannes needs the authors' device library '{module}' ({exc}); "
                "install it on the machine wired to the hand"
            ) from exc
        self.device_name = device_name
        self._clock = clock
        self._hannes = None
        self._clock_offset: float | None = None  # controller clock minus the device's

    def _now(self) -> float:
        return self._clock.now() if self._clock is not None else time.monotonic()

    def connect(self) -> None:
        try:
            self._hannes = self._api.Hannes(device_name=self.device_name, timeout=None)
            self._hannes.connect()
            self._hannes.enable_reply_measurements()
            self._hannes.set_control_modality(self._api.HControlModality.CONTROL_UNITY)
        except Exception as exc:
            raise LinkLost(f"cannot connect to {self.device_name}: {exc}") from exc

    def read(self) -> ProsthesisState:
        """The newest state packet. Its own `time` (when the library gives one) dates it, so a
        link that stops updating shows up as stale readings to the watchdog."""
        try:
            state = self._hannes.hannes_state
            encoders = [float(state["joints"][d.name]["position"]) for d in ENCODED_DOFS]
            packet_time = state.get("time")
        except Exception as exc:
            raise LinkLost(f"no state from {self.device_name}: {exc}") from exc
        now = self._now()
        if packet_time is None:
            return ProsthesisState(now, np.array(encoders))
        if self._clock_offset is None:
            self._clock_offset = now - float(packet_time)
        return ProsthesisState(float(packet_time) + self._clock_offset, np.array(encoders))

    def send(self, command: np.ndarray) -> None:
        values = round_half_up(np.asarray(command, dtype=float))
        if not np.all(np.isfinite(values)):
            raise ValueError(f"refusing to send a non-finite command {command}")
        try:
            for dof, value in zip(DOFS, values, strict=True):
                getattr(self._hannes, MOVE_CALLS[dof.name])(int(value))
        except Exception as exc:
            raise LinkLost(f"{self.device_name} did not take a command: {exc}") from exc

    def stop(self) -> None:
        if self._hannes is None:
            return
        try:
            self._hannes.move_wristPS(0)
        except Exception as exc:
            raise LinkLost(f"{self.device_name} did not take the stop: {exc}") from exc

    def disconnect(self) -> None:
        """Best effort: a link that is already gone cannot be closed more."""
        if self._hannes is not None:
            try:
                self._hannes.disconnect()
            except Exception as exc:
                log.warning("disconnecting %s failed: %s", self.device_name, exc)
            finally:
                self._hannes = None


class OpenCVCamera:
    """The palm camera as the authors open it, its settings checked after setting; frames go
    through the dataset's camera pipeline."""

    def __init__(self, index: int = CAMERA.opencv_device_index, clock=None, raw: bool = False):
        import cv2

        self._cv2 = cv2
        self._clock = clock
        self.raw = raw
        self.capture = cv2.VideoCapture(index)
        if not self.capture.isOpened():
            raise HannesError(f"cannot open camera {index} (is it plugged in? try --camera N)")
        wanted = {
            cv2.CAP_PROP_FRAME_WIDTH: CAMERA.raw_width,
            cv2.CAP_PROP_FRAME_HEIGHT: CAMERA.raw_height,
            cv2.CAP_PROP_AUTO_EXPOSURE: CAMERA.auto_exposure,
            cv2.CAP_PROP_EXPOSURE: CAMERA.exposure,
            cv2.CAP_PROP_GAIN: CAMERA.gain,
        }
        for prop, value in wanted.items():
            self.capture.set(prop, value)
        wrong = {p: self.capture.get(p) for p, v in wanted.items() if self.capture.get(p) != v}
        if wrong:
            self.capture.release()
            raise HannesError(f"camera {index} did not take the settings: got {wrong}")

    def read(self) -> Frame:
        ok, frame = self.capture.read()
        now = self._clock.now() if self._clock is not None else time.monotonic()
        if not ok or frame is None or frame.shape != CAMERA.raw_shape:
            raise HannesError("the palm camera returned no frame")
        return Frame(now, to_policy_frame(frame), frame if self.raw else None)

    def close(self) -> None:
        self.capture.release()


class WallClock:
    """Wall time for the device loop."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)


class LatestFrameCamera:
    """Reads a blocking camera in a background thread and hands out the newest frame, so the
    control loop never waits for the camera; a camera that stops leaves the newest frame
    getting old, which the watchdog sees."""

    def __init__(self, camera, timeout_s: float = 2.0):
        self.camera = camera
        self._lock = threading.Lock()
        self._frame: Frame | None = None
        self._running = True
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name="palm-camera", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while self._frame is None and time.monotonic() < deadline and self.error is None:
            time.sleep(0.01)
        if self._frame is None:
            self.close()
            raise HannesError(f"the palm camera gave no frame in {timeout_s} s ({self.error})")

    def _run(self) -> None:
        while self._running:
            try:
                frame = self.camera.read()
            except Exception as exc:  # keep the last frame; the watchdog sees it age
                self.error = exc
                time.sleep(0.01)
                continue
            with self._lock:
                self._frame = frame

    def read(self) -> Frame:
        with self._lock:
            return self._frame

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=1.0)
        if hasattr(self.camera, "close"):
            self.camera.close()


def hannes_device(
    camera_index: int, label: dict, *, module: str = HANNES_MODULE, raw_frames: bool = False
):
    """A session `Device` on the real hand: wall clock, pyHannesAPI, OpenCV, the keyboard."""
    clock = WallClock()
    prosthesis = HannesProsthesis(module, clock=clock)
    camera = LatestFrameCamera(OpenCVCamera(camera_index, clock, raw=raw_frames))
    keys = PynputKeys(clock)

    def close() -> None:
        camera.close()
        keys.close()

    return Device(
        prosthesis=prosthesis,
        camera=camera,
        clock=clock,
        keys=keys,
        next_trial=lambda k: {**label, "index": k, "source": "hannes"},
        close=close,
    )
