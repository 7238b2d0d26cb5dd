"""The model's fixed numbers, each defined once (docs/MODEL.md)."""

POSITIONS = 30  # token Positions 1..30 of the default maze [paper]
X_INIT = 0.5  # every initial input of the network [paper]

# Judgments, as the kernel writes them
NONE, LEFT, RIGHT = 0, 1, 2
JUDGMENTS = ("none", "left", "right")

# Perceived tokens, as bits of one number
SEEN_L, SEEN_R = 1, 2
