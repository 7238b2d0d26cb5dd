"""The wire: Zenoh keys, the Zenoh config, the pool's envelopes and the T-maze payloads.
Nothing here imports numba or the kernel: decoding a message compiles nothing."""
