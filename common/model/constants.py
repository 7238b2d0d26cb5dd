"""The model's fixed numbers, each defined once (docs/MODEL.md)."""

POSITIONS = 30  # token Positions 1..30 of the default maze [paper]
X_INIT = 0.5  # every initial input of the network [paper]

# Judgments, as the kernel writes them
NONE, LEFT, RIGHT = 0, 1, 2
JUDGMENTS = ("none", "left", "right")

# Perceived tokens, as bits of one number
SEEN_L, SEEN_R = 1, 2

# The score's readings (docs/MODEL.md section 9): a run setting's value, and its code in the kernel
# (the index in the tuple).  The first of each is the reading every run had before they were settings.
GATES = ("each-positive", "sum-positive", "each-arrival")  # when task 3 is run
CRASH_COUNTS = ("per-step", "per-contact")  # which refused moves count as crashes
