"""Number of episodes the kernel runs side by side (a multiple of the SIMD width)."""
LANES = 16
