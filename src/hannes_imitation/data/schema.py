"""Names and versions of the dataset store layout (the authors' merged zarr format).

Schema 1 is the authors' layout as their merge script writes it (no version attribute). Schema 2
is the same layout written by this project, plus a `schema_version` attribute and one rule that
makes appends atomic: the label list in the root attributes is the commit record. Episodes beyond
``len(attrs['label'])`` and data rows beyond the last committed episode end are an interrupted
append's leftovers; readers ignore them and the next writer removes them.
"""

from __future__ import annotations

from ..device import CAMERA, DOFS, ENCODED_DOFS

IMAGE_KEY = "image_in_hand"
ACTION_KEYS: tuple[str, ...] = tuple(d.action_key for d in DOFS)
ENCODER_KEYS: tuple[str, ...] = tuple(d.encoder_key for d in ENCODED_DOFS)
LOWDIM_KEYS: tuple[str, ...] = ACTION_KEYS + ENCODER_KEYS
DATA_KEYS: tuple[str, ...] = (IMAGE_KEY, *LOWDIM_KEYS)
#: Privileged and optional, (N, 3) float32: the unit direction of gravity in the palm camera's
#: frame (MuJoCo camera axes: x right, y up, z out of the lens), which gives the camera's roll
#: and pitch. Only the simulation knows it (the device has no P/S encoder); a store holds it for
#: all of its episodes or for none, and training can regress it as an auxiliary target.
GRAVITY_KEY = "camera_gravity"
OPTIONAL_KEYS: tuple[str, ...] = (GRAVITY_KEY,)
IMAGE_SHAPE: tuple[int, int, int] = CAMERA.policy_shape

DATA_GROUP = "data"
META_GROUP = "meta"
EPISODE_ENDS = "episode_ends"
LABEL_ATTR = "label"
SCHEMA_ATTR = "schema_version"

AUTHORS_SCHEMA = 1
CURRENT_SCHEMA = 2
KNOWN_SCHEMAS = (AUTHORS_SCHEMA, CURRENT_SCHEMA)
