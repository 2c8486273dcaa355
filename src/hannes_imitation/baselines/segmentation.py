"""The visual-servo baseline's segmenter: a tiny U-Net, its training data from the simulation,
its training loop, and its checkpoints (safetensors + JSON, no pickle).

Vasile et al. segment the target with DINOv2Det into parts labelled *top-grasp* or *side-grasp*
(Vasile et al., ICRA 2025, arXiv 2502.17265). This segmenter does the same at the scale of
this project: each pixel of the palm frame is background, top-grasp object or side-grasp
object. The object mask is "not
background"; the grasp type the baseline turns to is the vote of the tracked segment's pixels.
A binary mask alone cannot tell the two apart here: seen along its approach, the banana (taken
from the top) is as elongated as the mustard bottle (taken from the side).

As in the paper, it is trained only on uncluttered table scenes of the 5 unseen objects. Frames
are the palm camera's 128x96 policy images, through the same pipeline as every frame a policy
sees, rendered with the forearm placed along simulated approaches and the wrist scattered around
the grasp angles; labels are `GraspSim.object_mask` rendered at the frame's own size (each pixel
sampled at its centre, the same sampling as the area-resized frame) with the grasp plan's kind.
Most scenes get a table, walls and floor of random plain colours (`_randomize_look`).

torch is imported inside the functions that need it, so the rest of the CLI runs without it.
"""

from __future__ import annotations

import itertools
import json
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..device import CAMERA, WRIST_FE, WRIST_PS_RANGE_DEG, wrist_fe_deg, wrist_fe_units
from ..errors import HannesError
from ..folders import write_folder_atomically
from ..provenance import git_commit
from ..tasks import UNSEEN_OBJECTS

#: Pixel classes, in output-channel order.
CLASSES: tuple[str, ...] = ("background", "top", "side")
BACKGROUND, TOP, SIDE = 0, 1, 2
#: A grasp plan's kind -> the class its object's pixels get (a handle is held from the side).
KIND_CLASS = {"top": TOP, "side": SIDE, "handle": SIDE}

WEIGHTS_FILE = "model.safetensors"
META_FILE = "segmenter.json"
PREVIEW_FILE = "preview.png"
HISTORY_FILE = "history.json"
FORMAT = "hannes-imitation-segmenter"
FORMAT_VERSION = 1

FRAMES_PER_SCENE = 6  # palm frames per randomized table scene
WRIST_PS_SCATTER_DEG = 25.0  # the wrist around the grasp angles: P/S standard deviation...
WRIST_FE_SCATTER_UNITS = 15.0  # ...and F/E standard deviation
RANDOM_WRIST_SHARE = 0.1  # frames with the wrist anywhere in its range (mostly no object)


@dataclass(frozen=True)
class SegmenterConfig:
    """The network's shape: a stride-2 stem, a U-Net over `channels`, logits upsampled x2."""

    channels: tuple[int, ...] = (16, 32, 64)
    image_shape: tuple[int, int] = (CAMERA.policy_height, CAMERA.policy_width)
    classes: tuple[str, ...] = CLASSES
    groups: int = 4  # GroupNorm groups: batch-independent, so eval matches training

    def __post_init__(self):
        if not self.channels or any(c % self.groups for c in self.channels):
            raise HannesError(f"segmenter channels {self.channels} must be multiples of groups")
        h, w = self.image_shape
        stride = 2 ** (len(self.channels) + 1)  # the stem and one pooling per level
        if h % stride or w % stride:
            raise HannesError(f"segmenter image {h}x{w} must be divisible by {stride}")

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SegmenterConfig:
        try:
            return cls(
                channels=tuple(data["channels"]),
                image_shape=tuple(data["image_shape"]),
                classes=tuple(data["classes"]),
                groups=int(data["groups"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise HannesError(f"segmenter config is incomplete or malformed: {exc}") from exc


def build_model(config: SegmenterConfig):
    """The tiny U-Net as a torch module (logits (B, classes, H, W) for uint8-range inputs)."""
    import torch
    from torch import nn

    def block(c_in: int, c_out: int) -> nn.Sequential:
        return nn.Sequential(
            nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
            nn.GroupNorm(config.groups, c_out),
            nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
            nn.GroupNorm(config.groups, c_out),
            nn.ReLU(inplace=True),
        )

    class TinyUNet(nn.Module):
        def __init__(self):
            super().__init__()
            ch = config.channels
            self.stem = nn.Sequential(
                nn.Conv2d(3, ch[0], 3, stride=2, padding=1, bias=False),
                nn.GroupNorm(config.groups, ch[0]),
                nn.ReLU(inplace=True),
            )
            self.down = nn.ModuleList(
                [block(ch[0], ch[0])] + [block(a, b) for a, b in itertools.pairwise(ch)]
            )
            self.bottom = block(ch[-1], ch[-1])
            self.up = nn.ModuleList([block(2 * c, p) for c, p in itertools.pairwise(ch[::-1])])
            self.last = block(2 * ch[0], ch[0])
            self.head = nn.Conv2d(ch[0], len(config.classes), 1)

        def forward(self, x):
            x = (x - 127.5) / 64.0
            x = self.stem(x)
            skips = []
            for down in self.down:
                x = down(x)
                skips.append(x)
                x = nn.functional.max_pool2d(x, 2)
            x = self.bottom(x)
            for up, skip in zip([*self.up, self.last], skips[::-1], strict=True):
                x = nn.functional.interpolate(x, size=skip.shape[-2:], mode="nearest")
                x = up(torch.cat([x, skip], 1))
            logits = self.head(x)
            return nn.functional.interpolate(
                logits, scale_factor=2, mode="bilinear", align_corners=False
            )

    return TinyUNet()


@contextmanager
def torch_threads(n: int | None):
    """Run a block with `n` torch CPU threads (None: leave as is), restoring the count after."""
    import torch

    if n is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class Segmenter:
    """A trained segmenter: `labels(image)` gives each pixel's class for a policy frame.

    Inference runs on `threads` CPU threads (default 1): for a net this small, more threads cost
    more in synchronisation than they save, badly so on a busy machine (measured on 2 shared
    cores: 5 ms per frame on one thread, over 100 ms on two)."""

    def __init__(
        self, model, config: SegmenterConfig, device: str = "cpu", meta=None, threads: int = 1
    ):
        self.model, self.config, self.device = model.to(device).eval(), config, device
        self.meta = meta or {}
        self.threads = threads if str(device) == "cpu" else None

    def logits(self, images: np.ndarray):
        """(B, H, W, 3) uint8 RGB -> (B, classes, H, W) float tensor."""
        import torch

        images = np.asarray(images)
        expected = tuple(self.config.image_shape)
        if images.ndim != 4 or images.shape[1:3] != expected or images.shape[3] != 3:
            raise HannesError(
                f"segmenter input must be (B, {expected[0]}, {expected[1]}, 3) RGB, "
                f"got {images.shape}"
            )
        x = torch.as_tensor(images, device=self.device).permute(0, 3, 1, 2).float()
        with torch_threads(self.threads), torch.inference_mode():
            return self.model(x)

    def labels(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (H, W) uint8 classes (`CLASSES`)."""
        return self.logits(image[None])[0].argmax(0).to("cpu").numpy().astype(np.uint8)


# -- training data -----------------------------------------------------------------------------
def _place(sim, rng: np.random.Generator) -> None:
    """Put the forearm at a random moment of the user's approach and scatter the wrist."""
    import mujoco

    from ..sim.env import USER_JOINTS

    user, plan = sim.user, sim.plan
    t = rng.uniform(0.0, user.arrival_time)
    wrist = user.approach_position(t)
    ps_lo, ps_hi = np.radians(WRIST_PS_RANGE_DEG)
    if rng.random() < RANDOM_WRIST_SHARE:
        ps, fe = rng.uniform(ps_lo, ps_hi), rng.uniform(WRIST_FE.low, WRIST_FE.high)
    else:
        ps = plan.ps_rad + np.radians(rng.normal(0.0, WRIST_PS_SCATTER_DEG))
        fe = wrist_fe_units(np.degrees(plan.fe_rad)) + rng.normal(0.0, WRIST_FE_SCATTER_UNITS)
    pose = dict(zip(USER_JOINTS, (*wrist, plan.forearm_yaw, plan.forearm_pitch), strict=True))
    pose["wrist_PS"] = float(np.clip(ps, ps_lo, ps_hi))
    pose["wrist_FE"] = np.radians(wrist_fe_deg(float(np.clip(fe, WRIST_FE.low, WRIST_FE.high))))
    for joint, value in pose.items():
        sim.data.qpos[sim.model.joint(joint).qposadr[0]] = value
    mujoco.mj_forward(sim.model, sim.data)


#: Scene surfaces whose look is randomized in training renders, and the share of scenes that
#: keep the simulation's own look (wooden table, beige walls, grey floor).
RANDOMIZED_GEOMS = ("table_top", "back_wall", "side_wall", "floor")
PLAIN_LOOK_SHARE = 0.4


def _randomize_look(sim, rng: np.random.Generator) -> None:
    """Give the table, walls and floor random plain colours (light to dark, grey to saturated):
    every simulated table is the same wood, and a network that learns "not wood = object" takes
    any white surface (a shelf) for the baseball. Real tables and rooms vary; this stands in for
    that variety, not for other scenes: the frames stay uncluttered table scenes."""
    if rng.random() < PLAIN_LOOK_SHARE:
        return
    import colorsys

    model = sim.model
    for name in RANDOMIZED_GEOMS:
        geom = model.geom(name).id
        hue, saturation, value = rng.random(), rng.uniform(0, 0.7), rng.uniform(0.15, 1.0)
        model.geom_matid[geom] = -1  # plain colour, no texture
        model.geom_rgba[geom] = (*colorsys.hsv_to_rgb(hue, saturation, value), 1.0)


def render_training_frames(
    n_frames: int,
    seed: int = 0,
    objects: tuple[str, ...] = UNSEEN_OBJECTS,
    scenario: str = "table",
    progress: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`n_frames` palm frames (N, H, W, 3) uint8 RGB, their labels (N, H, W) uint8 and the scene
    index of each frame (N,), from table scenes cycling over `objects`."""
    from tqdm import tqdm

    from ..sim.env import GraspSim  # (importing ..sim sets MUJOCO_GL before mujoco loads)

    if n_frames < 1:
        raise HannesError(f"--frames must be at least 1, got {n_frames}")
    h, w = CAMERA.policy_height, CAMERA.policy_width
    images = np.empty((n_frames, h, w, 3), np.uint8)
    labels = np.empty((n_frames, h, w), np.uint8)
    scenes = np.empty(n_frames, np.int64)
    rng = np.random.default_rng(seed)
    bar = tqdm(total=n_frames, disable=not progress, unit="frame", desc="rendering")
    i = scene = 0
    try:
        while i < n_frames:
            name = objects[scene % len(objects)]
            sim = GraspSim(scenario, name, seed * 100_003 + scene)
            _randomize_look(sim, rng)
            try:
                for _ in range(min(FRAMES_PER_SCENE, n_frames - i)):
                    _place(sim, rng)
                    images[i] = sim.observe().image
                    mask = sim.object_mask(width=w, height=h)
                    labels[i] = np.where(mask, KIND_CLASS[sim.plan.kind], BACKGROUND)
                    scenes[i] = scene
                    i += 1
                    bar.update()
            finally:
                sim.close()
            scene += 1
    finally:
        bar.close()
    return images, labels, scenes


# -- training ----------------------------------------------------------------------------------
@dataclass
class SegmenterTrainResult:
    path: Path
    segmenter: Segmenter  # the trained network, as saved
    history: list[dict[str, float]] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)


def _augment(x, generator):
    """Photometric jitter and horizontal flips of a uint8-range batch (B, 3, H, W)."""
    import torch

    b = x.shape[0]
    r = torch.rand(b, 5, generator=generator)
    gain = (0.7 + 0.6 * r[:, 0]).view(b, 1, 1, 1)  # brightness
    tint = 0.9 + 0.2 * torch.rand(b, 3, 1, 1, generator=generator)  # white balance
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    contrast = (0.75 + 0.5 * r[:, 1]).view(b, 1, 1, 1)
    x = ((x - mean) * contrast + mean) * gain * tint
    x = x + 6.0 * torch.randn(x.shape, generator=generator)
    return x.clamp(0, 255), r[:, 2] < 0.5


def segmentation_metrics(predicted: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Object IoU (any object class vs background) and grasp-type accuracy on the object
    pixels found, for label arrays of the same shape."""
    p_obj, t_obj = predicted != BACKGROUND, truth != BACKGROUND
    union = np.logical_or(p_obj, t_obj).sum()
    both = np.logical_and(p_obj, t_obj)
    return {
        "object_iou": float(both.sum() / union) if union else 1.0,
        "grasp_type_accuracy": float((predicted[both] == truth[both]).mean())
        if both.any()
        else 1.0,
    }


def train_segmenter(
    out: str | Path,
    frames: int = 2000,
    epochs: int = 12,
    *,
    seed: int = 0,
    batch_size: int = 32,
    lr: float = 3e-3,
    val_share: float = 0.15,
    config: SegmenterConfig | None = None,
    device: str = "cpu",
    threads: int | None = None,
    progress: bool = True,
    data: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> SegmenterTrainResult:
    """Render `frames` table-scene frames of the unseen objects (or use `data`), train for
    `epochs` and write the checkpoint folder `out` with a preview PNG and the loss history.
    `threads`: torch CPU threads for training (None: torch's default)."""
    with torch_threads(threads):
        return _train_segmenter(
            out, frames, epochs, seed, batch_size, lr, val_share, config, device, progress, data
        )


def _train_segmenter(
    out, frames, epochs, seed, batch_size, lr, val_share, config, device, progress, data
) -> SegmenterTrainResult:
    import torch
    from tqdm import tqdm

    if epochs < 1:
        raise HannesError(f"--epochs must be at least 1, got {epochs}")
    config = config or SegmenterConfig()
    out = Path(out)
    if out.exists() and not (out / META_FILE).is_file() and any(out.iterdir()):
        raise HannesError(f"{out} exists and is not a segmenter checkpoint: choose a new --out")
    t0 = time.perf_counter()
    images, labels, scenes = data or render_training_frames(frames, seed, progress=progress)
    # hold out whole scenes, so validation frames are not near-copies of training ones
    rng = np.random.default_rng(seed)
    scene_ids = np.unique(scenes)
    n_val = max(1, round(len(scene_ids) * val_share)) if len(scene_ids) >= 3 else 0
    val_scenes = rng.choice(scene_ids, size=n_val, replace=False) if n_val else []
    val = np.isin(scenes, val_scenes)
    train_idx, val_idx = np.flatnonzero(~val), np.flatnonzero(val)

    torch.manual_seed(seed)
    model = build_model(config).to(device)
    x_all = torch.as_tensor(images).permute(0, 3, 1, 2).float()
    y_all = torch.as_tensor(labels).long()
    counts = torch.bincount(y_all[train_idx].flatten(), minlength=len(config.classes)).float()
    weights = (counts.sum() / counts.clamp(min=1)).sqrt()  # rarer classes weigh more, softly
    loss_fn = torch.nn.CrossEntropyLoss(weight=(weights / weights.min()).to(device))
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(1, -(-len(train_idx) // batch_size))
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=lr, total_steps=epochs * steps_per_epoch, pct_start=0.15
    )
    generator = torch.Generator().manual_seed(seed)
    history: list[dict[str, float]] = []
    bar = tqdm(total=epochs * steps_per_epoch, disable=not progress, unit="batch")
    try:
        for epoch in range(epochs):
            model.train()
            bar.set_description(f"epoch {epoch + 1}/{epochs}")
            order = torch.as_tensor(train_idx)[torch.randperm(len(train_idx), generator=generator)]
            loss_sum = 0.0
            for start in range(0, len(order), batch_size):
                batch = order[start : start + batch_size]
                x, flip = _augment(x_all[batch], generator)
                y = y_all[batch]
                x[flip], y[flip] = x[flip].flip(-1), y[flip].flip(-1)
                loss = loss_fn(model(x.to(device)), y.to(device))
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                schedule.step()
                loss_sum += loss.item() * len(batch)
                bar.set_postfix(loss=f"{loss.item():.4f}")
                bar.update()
            record = {"epoch": epoch + 1, "train_loss": loss_sum / len(order)}
            if len(val_idx):
                segmenter = Segmenter(model, config, device)
                predicted = _predict_all(segmenter, images[val_idx])
                record.update(segmentation_metrics(predicted, labels[val_idx]))
                model.train()
            history.append(record)
            if progress:
                line = f"epoch {epoch + 1}: loss {record['train_loss']:.4f}"
                if "object_iou" in record:
                    line += (
                        f"  val object IoU {record['object_iou']:.3f}"
                        f"  grasp type {record['grasp_type_accuracy']:.3f}"
                    )
                tqdm.write(line)
    finally:
        bar.close()
    model.eval()
    metrics = {k: v for k, v in history[-1].items() if k != "epoch"}
    extra = {
        "frames": len(images),
        "train_frames": len(train_idx),
        "val_frames": len(val_idx),
        "epochs": epochs,
        "seed": seed,
        "batch_size": batch_size,
        "lr": lr,
        "scenario": "table",
        "objects": list(UNSEEN_OBJECTS),
        "metrics": metrics,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    save_segmenter(model, config, out, extra)
    (out / HISTORY_FILE).write_text(json.dumps(history, indent=2))
    segmenter = Segmenter(model, config, device)
    shown = val_idx if len(val_idx) else train_idx
    pick = shown[np.linspace(0, len(shown) - 1, min(6, len(shown))).astype(int)]
    plot_predictions(segmenter, images[pick], labels[pick], out / PREVIEW_FILE)
    return SegmenterTrainResult(out, segmenter, history, metrics)


def _predict_all(segmenter: Segmenter, images: np.ndarray, batch: int = 64) -> np.ndarray:
    chunks = [
        segmenter.logits(images[i : i + batch]).argmax(1).to("cpu").numpy()
        for i in range(0, len(images), batch)
    ]
    return np.concatenate(chunks).astype(np.uint8)


#: Drawing colours (RGB) of the classes: background, top grasp, side grasp.
CLASS_COLOURS = np.array([[0, 0, 0], [40, 120, 255], [255, 150, 30]], np.uint8)


def overlay(image: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The labels painted over a dimmed grey copy of the frame (top blue, side orange), so a
    mask reads the same whatever the object's own colour."""
    grey = image.astype(np.float32).mean(-1, keepdims=True).repeat(3, -1)
    painted = 0.35 * grey
    obj = labels != BACKGROUND
    painted[obj] = 0.25 * grey[obj] + 0.75 * CLASS_COLOURS[labels[obj]]
    return painted.astype(np.uint8)


def plot_predictions(segmenter: Segmenter, images, labels, path: str | Path) -> Path:
    """A PNG: per frame, the image, the true labels and the predicted ones."""
    import cv2

    predicted = _predict_all(segmenter, images)
    scale = 2
    rows = []
    for image, truth, guess in zip(images, labels, predicted, strict=True):
        panels = [image, overlay(image, truth), overlay(image, guess)]
        row = np.concatenate(
            [
                cv2.resize(p, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
                for p in panels
            ],
            axis=1,
        )
        iou = segmentation_metrics(guess, truth)["object_iou"]
        for x, text in (
            (4, "frame"),
            (4 + image.shape[1] * scale, "true"),
            (4 + 2 * image.shape[1] * scale, f"predicted IoU {iou:.2f}"),
        ):
            cv2.putText(row, text, (x, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
        rows.append(row)
    grid = np.concatenate(rows, axis=0)
    legend = np.zeros((18, grid.shape[1], 3), np.uint8)
    cv2.putText(
        legend,
        "blue: top-grasp object   orange: side-grasp object",
        (4, 13),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.4,
        (255, 255, 255),
        1,
    )
    path = Path(path)
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate([grid, legend]), cv2.COLOR_RGB2BGR))
    return path


# -- checkpoints -------------------------------------------------------------------------------
def save_segmenter(model, config: SegmenterConfig, path: str | Path, extra: dict | None = None):
    """Write (or replace) a checkpoint folder atomically: weights and one JSON file."""
    from safetensors.torch import save_model

    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": config.to_dict(),
        "input": {
            "shape": [*config.image_shape, 3],
            "dtype": "uint8",
            "channel_order": CAMERA.policy_channel_order.value,
            "pipeline": "the palm camera's policy frame (frames.to_policy_frame)",
        },
        "code_version": __version__,
        "git_commit": git_commit(),
        "extra": extra or {},
    }

    # keep the history and preview a previous run left beside the weights
    with write_folder_atomically(path, keep=(HISTORY_FILE, PREVIEW_FILE)) as folder:
        save_model(model, str(folder / WEIGHTS_FILE))
        (folder / META_FILE).write_text(json.dumps(meta, indent=2))
    return Path(path)


def load_segmenter(path: str | Path, device: str = "cpu") -> Segmenter:
    """A checkpoint folder (or either of its files) -> `Segmenter`, in eval mode."""
    path = Path(path)
    folder = path.parent if path.name in (WEIGHTS_FILE, META_FILE) else path
    hint = "train one with `hannes baseline train-segmenter --out DIR`"
    if not folder.exists():
        raise HannesError(f"segmenter {path} does not exist; {hint}")
    if not (folder / META_FILE).is_file() or not (folder / WEIGHTS_FILE).is_file():
        raise HannesError(
            f"{path} is not a segmenter checkpoint (need {META_FILE} and {WEIGHTS_FILE}); {hint}"
        )
    try:
        meta = json.loads((folder / META_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise HannesError(f"{folder / META_FILE} cannot be read: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise HannesError(f"{folder} is not a hannes-imitation segmenter checkpoint; {hint}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise HannesError(
            f"{folder} has segmenter format {meta.get('format_version')!r}; "
            f"this version reads {FORMAT_VERSION}"
        )
    config = SegmenterConfig.from_dict(meta.get("config") or {})
    if tuple(config.classes) != CLASSES:
        raise HannesError(f"{folder} predicts classes {config.classes}, expected {CLASSES}")
    from safetensors import SafetensorError
    from safetensors.torch import load_model

    model = build_model(config)
    try:
        load_model(model, str(folder / WEIGHTS_FILE), strict=True, device=device)
    except (SafetensorError, RuntimeError, OSError) as exc:
        raise HannesError(f"{folder / WEIGHTS_FILE} does not match its config: {exc}") from exc
    return Segmenter(model, config, device, meta)
