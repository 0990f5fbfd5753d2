"""NTU RGB+D labels and splits from the SsssCcccPpppRrrrAaaa file name: action classes, the
cross-subject list, mutual classes, and NTU's list of samples with missing skeletons."""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

# Cross-subject training performers: NTU120's 53 (Liu et al., TPAMI 2020); its first 20 are
# NTU60's X-Sub list (docs/formats.md#ntu-cross-subject), so one list serves both benchmarks.
XSUB_TRAIN = frozenset(
    (
        1,
        2,
        4,
        5,
        8,
        9,
        13,
        14,
        15,
        16,
        17,
        18,
        19,
        25,
        27,
        28,
        31,
        34,
        35,
        38,
        45,
        46,
        47,
        49,
        50,
        52,
        53,
        54,
        55,
        56,
        57,
        58,
        59,
        70,
        74,
        78,
        80,
        81,
        82,
        83,
        84,
        85,
        86,
        89,
        91,
        92,
        93,
        94,
        95,
        97,
        98,
        100,
        103,
    )
)
MUTUAL = frozenset(range(50, 61)) | frozenset(range(106, 121))
NAME_RE = re.compile(r"S(\d{3})C(\d{3})P(\d{3})R(\d{3})A(\d{3})")
SAMPLE_SETUP = 901  # setup number animgan's own sample files use (NTU has S001-S032)

# A1-A120 from shahroudy/NTURGB-D README.md (trailing period dropped, apostrophes made ASCII).
ACTIONS: tuple[str, ...] = (
    "drink water",
    "eat meal/snack",
    "brushing teeth",
    "brushing hair",
    "drop",
    "pickup",
    "throw",
    "sitting down",
    "standing up (from sitting position)",
    "clapping",
    "reading",
    "writing",
    "tear up paper",
    "wear jacket",
    "take off jacket",
    "wear a shoe",
    "take off a shoe",
    "wear on glasses",
    "take off glasses",
    "put on a hat/cap",
    "take off a hat/cap",
    "cheer up",
    "hand waving",
    "kicking something",
    "reach into pocket",
    "hopping (one foot jumping)",
    "jump up",
    "make a phone call/answer phone",
    "playing with phone/tablet",
    "typing on a keyboard",
    "pointing to something with finger",
    "taking a selfie",
    "check time (from watch)",
    "rub two hands together",
    "nod head/bow",
    "shake head",
    "wipe face",
    "salute",
    "put the palms together",
    "cross hands in front (say stop)",
    "sneeze/cough",
    "staggering",
    "falling",
    "touch head (headache)",
    "touch chest (stomachache/heart pain)",
    "touch back (backache)",
    "touch neck (neckache)",
    "nausea or vomiting condition",
    "use a fan (with hand or paper)/feeling warm",
    "punching/slapping other person",
    "kicking other person",
    "pushing other person",
    "pat on back of other person",
    "point finger at the other person",
    "hugging other person",
    "giving something to other person",
    "touch other person's pocket",
    "handshaking",
    "walking towards each other",
    "walking apart from each other",
    "put on headphone",
    "take off headphone",
    "shoot at the basket",
    "bounce ball",
    "tennis bat swing",
    "juggling table tennis balls",
    "hush (quite)",
    "flick hair",
    "thumb up",
    "thumb down",
    "make ok sign",
    "make victory sign",
    "staple book",
    "counting money",
    "cutting nails",
    "cutting paper (using scissors)",
    "snapping fingers",
    "open bottle",
    "sniff (smell)",
    "squat down",
    "toss a coin",
    "fold paper",
    "ball up paper",
    "play magic cube",
    "apply cream on face",
    "apply cream on hand back",
    "put on bag",
    "take off bag",
    "put something into a bag",
    "take something out of a bag",
    "open a box",
    "move heavy objects",
    "shake fist",
    "throw up cap/hat",
    "hands up (both hands)",
    "cross arms",
    "arm circles",
    "arm swings",
    "running on the spot",
    "butt kicks (kick backward)",
    "cross toe touch",
    "side kick",
    "yawn",
    "stretch oneself",
    "blow nose",
    "hit other person with something",
    "wield knife towards other person",
    "knock over other person (hit with body)",
    "grab other person's stuff",
    "shoot at other person with a gun",
    "step on foot",
    "high-five",
    "cheers and drink",
    "carry something with other person",
    "take a photo of other person",
    "follow other person",
    "whisper in other person's ear",
    "exchange things with other person",
    "support somebody with hand",
    "finger-guessing game (playing rock-paper-scissors)",
)


@lru_cache(maxsize=1)
def missing_skeletons() -> frozenset[str]:
    """The 535 NTU120 sample names NTU lists as having missing or incomplete skeletons."""
    text = (Path(__file__).with_name("ntu_missing_skeletons.txt")).read_text(encoding="ascii")
    return frozenset(ln.strip() for ln in text.splitlines() if ln.startswith("S"))


def labels_for(path: Path) -> dict:
    """Labels and ids from the SsssCcccPpppRrrrAaaa file name."""
    out: dict = {"dataset": "kinect-v2", "label": None, "subject": None, "meta": {}, "mutual": False, "warnings": []}
    m = NAME_RE.match(path.stem)
    if m is None:
        out["warnings"].append(f"file name {path.name} is not NTU's SsssCcccPpppRrrrAaaa: no labels")
        return out
    setup, camera, performer, replication, action = map(int, m.groups())
    meta = {
        "setup": setup,
        "camera": camera,
        "performer": performer,
        "replication": replication,
        "action": action,
        "action_code": f"A{action:03d}",
        "ntu_name": m.group(0),
    }
    if setup == SAMPLE_SETUP:
        out["dataset"] = "animgan-sample"
    elif 1 <= setup <= 32:
        # NTU120 contains NTU60 (S001-S017, A001-A060): one data set name for a file in both releases.
        out["dataset"] = "ntu-rgbd-120"
        meta["in_ntu60"] = setup <= 17 and action <= 60
        meta["xsub_split"] = "train" if performer in XSUB_TRAIN else "test"
        meta["xset_split"] = "train" if setup % 2 == 0 else "test"
        meta["xview_split"] = "train" if camera in (2, 3) else "test"
    else:
        out["warnings"].append(f"setup S{setup:03d} is outside NTU's S001-S032")
    if 1 <= action <= len(ACTIONS):
        out["label"] = ACTIONS[action - 1]
    else:
        out["warnings"].append(f"action A{action:03d} is outside NTU's A001-A120: no label")
    out["subject"] = f"P{performer:03d}"
    out["mutual"] = action in MUTUAL
    out["meta"] = meta
    return out
