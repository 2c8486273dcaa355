"""The paper's experimental vocabulary: scenarios and the YCB object sets.

Scenario names are what users type; `STORED_SCENARIO` maps them to the labels the authors'
tools write into `attrs['label'][i]['scenario']` (the handover is stored as ``'-'``).
"""

from __future__ import annotations

from .errors import HannesError

SCENARIOS: tuple[str, ...] = ("table", "shelf", "handover")
STORED_SCENARIO: dict[str, str] = {"table": "table", "shelf": "shelf", "handover": "-"}
SCENARIO_FROM_STORED: dict[str, str] = {v: k for k, v in STORED_SCENARIO.items()}
#: For error messages: the stored values a label's scenario may take.
VALID_STORED_SCENARIOS = ", ".join(repr(s) for s in SCENARIO_FROM_STORED)
SCENARIO_TITLE: dict[str, str] = {
    "table": "Table Grasp (#1)",
    "shelf": "Shelf Grasp (#2)",
    "handover": "Human-to-Hannes Handover (#3)",
}

#: The 15 training objects of the HannesImitationDataset, by YCB id.
SEEN_OBJECTS: tuple[str, ...] = (
    "004_sugar_box",
    "008_pudding_box",
    "009_gelatin_box",
    "013_apple",
    "016_pear",
    "017_orange",
    "019_pitcher_base",
    "021_bleach_cleanser",
    "024_bowl",
    "035_power_drill",
    "044_flat_screwdriver",
    "056_tennis_ball",
    "061_foam_brick",
    "065-b_cups",
    "065-g_cups",
)
#: The 5 objects held out of training.
UNSEEN_OBJECTS: tuple[str, ...] = (
    "006_mustard_bottle",
    "010_potted_meat_can",
    "011_banana",
    "025_mug",
    "055_baseball",
)
#: The objects that may fairly be grasped in any orientation (round, or nearly): the others are
#: "elongated", and a hand that meets them with the wrong wrist should fail.
ROUND_OBJECTS: tuple[str, ...] = (
    "013_apple",
    "016_pear",
    "017_orange",
    "056_tennis_ball",
    "055_baseball",
)
OBJECT_SETS: dict[str, tuple[str, ...]] = {
    "seen": SEEN_OBJECTS,
    "train": SEEN_OBJECTS,
    "unseen": UNSEEN_OBJECTS,
    "all": SEEN_OBJECTS + UNSEEN_OBJECTS,
}


def scenario_of_label(label: dict) -> str:
    """User-facing scenario name of an episode label (raises on an unknown stored value)."""
    stored = label.get("scenario")
    if stored not in SCENARIO_FROM_STORED:
        raise HannesError(
            f"unknown scenario {stored!r}; stored scenarios are " + VALID_STORED_SCENARIOS
        )
    return SCENARIO_FROM_STORED[stored]


def parse_scenarios(text: str) -> tuple[str, ...]:
    """A comma list of scenario names, or ``all``."""
    if text == "all":
        return SCENARIOS
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [s for s in names if s not in SCENARIOS]
    if unknown or not names:
        raise HannesError(
            f"unknown scenario(s) {', '.join(unknown) or repr(text)}; valid: "
            f"{', '.join(SCENARIOS)}, all"
        )
    return names


def parse_objects(text: str) -> tuple[str, ...]:
    """``seen`` (alias ``train``), ``unseen``, ``all``, or a comma list of YCB ids."""
    if text in OBJECT_SETS:
        return OBJECT_SETS[text]
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [s for s in names if s not in OBJECT_SETS["all"]]
    if unknown or not names:
        raise HannesError(
            f"unknown object(s) {', '.join(unknown) or repr(text)}; use seen, unseen, all or "
            "ids from: " + ", ".join(OBJECT_SETS["all"])
        )
    return names
