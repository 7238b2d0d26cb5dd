"""The T-maze model: maze, tokens, genome, parameters (pure data and numpy) and the compiled
episode kernel (`kernel`, `evaluate`; importing those compiles or loads numba code)."""
