"""The one table of gaze defaults, with the source of every value.

Angles in degrees, speeds in degrees per second, smoothing as SmartBody's per-frame (30 Hz)
decay factor in [0, 1].
"""

from __future__ import annotations

from gaze.keys import Key

# Joint limits per key: (pitch_up, pitch_down, heading, roll), magnitudes.
# Source: SmartBody me_ct_gaze.cpp l.36-47, the uncombined 5-key table (reference §3.1).
LIMITS: dict[Key, tuple[float, float, float, float]] = {
    Key.BACK: (15.0, 15.0, 30.0, 10.0),
    Key.CHEST: (6.0, 6.0, 15.0, 5.0),
    Key.NECK: (25.0, 25.0, 60.0, 20.0),
    Key.HEAD: (20.0, 20.0, 45.0, 15.0),
    Key.EYES: (35.0, 35.0, 40.0, 0.0),
}

# Head (body chain) speed. Source: SmartBody me_ct_gaze.cpp comment, October 2008
# "gaze paper update" settings (reference §3.2).
HEAD_SPEED = 180.0

# Eye speed. Source: same October 2008 settings (reference §3.2).
EYE_SPEED = 1000.0

# Smoothing per key. Source: October 2008 settings: back 0.3 (BACK and CHEST share it),
# neck 0.1 (NECK and HEAD share it in SmartBody's combined cervical key), eyes 0.
SMOOTHING: dict[Key, float] = {
    Key.BACK: 0.3,
    Key.CHEST: 0.3,
    Key.NECK: 0.1,
    Key.HEAD: 0.1,
    Key.EYES: 0.0,
}

# Blend weight per key. Source: SmartBody MeCtGaze::init, 1.0 for every key (reference §3.4).
BLEND: dict[Key, float] = {k: 1.0 for k in Key}

# Within this angle a controller counts as having acquired its target (BML `ready` feedback).
# Source: design choice of this project (SmartBody reports no acquisition).
ACQUIRED_DEG = 1.0

# A running controller whose gaze direction has turned slower than SETTLED_DEG_PER_S for
# SETTLED_SECONDS, fully faded in, has stopped: if it has not acquired its target, its limits
# hold it short (BML `ready` then). Source: design choice of this project; the rate is far
# below any head or eye movement, and the hold outlasts the instant a chasing gaze reverses.
SETTLED_DEG_PER_S = 1.0
SETTLED_SECONDS = 0.1

# The human profile's limits per key: (pitch_up, pitch_down, heading, roll), magnitudes.
# Eyes: the oculomotor range measured from photographs (Eye (Lond) 2019, PMID 30837710:
# elevation 28, depression 47, abduction 44 deg), kept a little inside it (gaze-physiology
# E4: yaw <= 45, up <= 30-35, down <= 45). Neck and head: together yaw 80, flexion 50,
# extension 60, lateral 40 (gaze-physiology §2.5, the default human envelope), shared 55/45
# between the cervical spine and the skull (about half of the rotation is at C1-C2). The torso
# keeps SmartBody's values.
HUMAN_LIMITS: dict[Key, tuple[float, float, float, float]] = {
    Key.BACK: (15.0, 15.0, 30.0, 10.0),
    Key.CHEST: (6.0, 6.0, 15.0, 5.0),
    Key.NECK: (33.0, 27.0, 44.0, 22.0),
    Key.HEAD: (27.0, 23.0, 36.0, 18.0),
    Key.EYES: (30.0, 40.0, 45.0, 0.0),
}

# In the human profile the laws set every velocity; the speed limit only stops a joint from
# ever turning faster than this (deg/s): above any head or eye velocity the laws produce, so it
# binds only when a parameter asks for it (sbm:joint-speed).
HUMAN_MAX_SPEED = 5000.0
