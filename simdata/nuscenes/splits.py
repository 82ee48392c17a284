"""The official nuScenes scene splits (facts from nuscenes-devkit's utils/splits.py): v1.0-trainval's 700 train
and 150 val scenes, v1.0-test's 150 scenes and v1.0-mini's 8 + 2.

The reader uses them for a folder without a splits.json (the real dataset). The exporter names its scenes from
them, so that the peers' unchanged split code (`create_splits_scenes()[split]`) trains on this project's train
split and scores on its test split: train episodes take official train names, test episodes official val
names, and val episodes (this project's model selection, which the peers do not use) official test names.
"""

from __future__ import annotations

from simdata.storage import DatasetError

_TRAIN = (
    "1-2 4-11 19-34 41-76 120-135 138-139 149-152 154-155 157-168 170-185 187-188 190-196 199-200 202-204 206-214 "
    "218-220 222 224-264 283-306 315-318 321 323-324 328 347-386 388-403 405-408 410-459 461-465 467-469 471-472 "
    "474-480 499-502 504-515 517-518 525-539 541-546 566 568 570-578 580 582-600 639-679 681 683-689 695-698 "
    "700-701 703-719 726-728 730-731 733-741 744 746-747 749-752 757-765 767-769 786-787 789-792 803-806 808-813 "
    "815-817 819-822 847-856 858 860-866 868-873 875-878 880 882-903 945 947 949 952-953 955-961 975-984 988-992 "
    "994-1025 1044-1058 1074-1102 1104-1110"
)
_VAL = (
    "3 12-18 35-36 38-39 92-110 221 268-278 329-332 344-346 519-524 552-565 625-627 629-630 632-638 770-771 775 "
    "777-778 780-784 794-800 802 904-917 919-931 962-963 966-969 971-972 1059-1073"
)
_TEST = (
    "77-91 111-119 140 142-148 265-266 279-282 307-314 333-343 481-498 547-551 601-604 606-624 827-831 833-842 "
    "844-846 932-933 935-943 1026-1043"
)
MINI_TRAIN = ("scene-0061", "scene-0553", "scene-0655", "scene-0757", "scene-0796", "scene-1077", "scene-1094",
              "scene-1100")  # fmt: skip
MINI_VAL = ("scene-0103", "scene-0916")


def _expand(ranges: str) -> tuple[str, ...]:
    out = []
    for part in ranges.split():
        lo, _, hi = part.partition("-")
        out += [f"scene-{n:04d}" for n in range(int(lo), int(hi or lo) + 1)]
    return tuple(out)


TRAINVAL_TRAIN, TRAINVAL_VAL, TEST = _expand(_TRAIN), _expand(_VAL), _expand(_TEST)


def official_split(version: str, split: str, scenes: set[str]) -> set[str]:
    """The scenes of `scenes` in this project's `split` by the official split of `version`: train is train (or
    mini_train); val and test are both the official val (or mini_val), on which the peers report."""
    if version == "v1.0-mini":
        names = set(MINI_TRAIN) if split == "train" else set(MINI_VAL)
    elif version == "v1.0-trainval":
        names = set(TRAINVAL_TRAIN) if split == "train" else set(TRAINVAL_VAL)
    else:
        raise DatasetError(f"{version}: no official split of this version is known here; write a splits.json "
                           "beside its tables with lists of scene names under train, val and test")  # fmt: skip
    return names & scenes


def export_names(version: str) -> dict[str, tuple[str, ...]]:
    """The official scene names an export of `version` gives to this project's train, val and test episodes."""
    if version == "v1.0-mini":
        return {"train": MINI_TRAIN, "val": TEST, "test": MINI_VAL}
    return {"train": TRAINVAL_TRAIN, "val": TEST, "test": TRAINVAL_VAL}
