"""LeRobot dataset v3.0: export a store to it and import one back.

The layout is LeRobot's (codebase version v3.0): `meta/info.json` (features, fps, path
templates), `meta/stats.json`, `meta/tasks.parquet` (task strings indexed by `task_index`),
episode metadata in `meta/episodes/chunk-XXX/file-XXX.parquet`, frames in
`data/chunk-XXX/file-XXX.parquet` and the palm camera as MP4 files in
`videos/observation.images.palm/chunk-XXX/file-XXX.mp4`, several episodes per file, each found
by its `from_timestamp`. Features follow LeRobot's naming: `observation.images.palm` (the
policy-size RGB frames), `observation.state` = the encoders [hand, wrist_FE] in raw ticks,
`action` = the references [hand, wrist_FE, wrist_PS] in device units, at the control rate.
Tasks are sentences made from the scenario and the object ("grasp the 013_apple from the
table"); each episode also carries its full label as JSON (`hannes_label`), so an import gives
back exactly the labels that were exported.

Videos are H.264 (yuv420p) by default, AV1 (LeRobot's own default) as an option, both lossy;
`lossless` writes RGB H.264 at qp 0 (libx264rgb), which gives back every pixel exactly.
pyarrow and PyAV come with the `interop` extra.

This module holds what the export (`lerobot_export`) and the import (`lerobot_import`) share:
the features' names, the paths, the codecs, tasks and labels (the two commands are in
`data.commands`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..device import CONTROL_RATE_HZ, DOFS, ENCODED_DOFS
from ..tasks import STORED_SCENARIO, scenario_of_label

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "hannes"
FPS = round(CONTROL_RATE_HZ)
IMAGE_FEATURE = "observation.images.palm"
STATE_FEATURE = "observation.state"
ACTION_FEATURE = "action"
STATE_NAMES = [d.name for d in ENCODED_DOFS]
ACTION_NAMES = [d.name for d in DOFS]
LABEL_COLUMN = "hannes_label"  # the episode's label as JSON; not a LeRobot field

# LeRobot's v3.0 paths.
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"

TASK_TEMPLATES: dict[str, str] = {
    "table": "grasp the {object} from the table",
    "shelf": "grasp the {object} from the shelf",
    "handover": "take the {object} handed over by a person",
}
UNNAMED_OBJECT = "object"


@dataclass(frozen=True)
class VideoCodec:
    encoder: str  # the FFmpeg encoder PyAV opens
    codec: str  # the stream's codec name, as LeRobot's info.json records it
    pix_fmt: str
    options: dict[str, str]
    lossless: bool


#: Choices of `hannes dataset export-lerobot --codec`. GOP 2, as LeRobot encodes, keeps random
#: access to any frame cheap.
CODECS: dict[str, VideoCodec] = {
    "h264": VideoCodec("libx264", "h264", "yuv420p", {"crf": "18", "g": "2"}, False),
    "av1": VideoCodec("libsvtav1", "av1", "yuv420p", {"crf": "30", "g": "2", "preset": "8"}, False),
    "lossless": VideoCodec("libx264rgb", "h264", "rgb24", {"qp": "0", "g": "2"}, True),
}
DEFAULT_CODEC = "h264"


def task_of_label(label: dict) -> str:
    """The LeRobot task sentence of an episode: its scenario and object."""
    obj = label.get("object") or UNNAMED_OBJECT
    return TASK_TEMPLATES[scenario_of_label(label)].format(object=obj)


def label_of_task(task: str) -> dict | None:
    """The label a task sentence describes (scenario and object), or None if it names none."""
    for scenario, template in TASK_TEMPLATES.items():
        pattern = "^" + re.escape(template).replace(re.escape("{object}"), "(?P<object>.+)") + "$"
        match = re.match(pattern, task.strip())
        if match:
            label = {"scenario": STORED_SCENARIO[scenario]}
            if match["object"] != UNNAMED_OBJECT:
                label["object"] = match["object"]
            return label
    return None
