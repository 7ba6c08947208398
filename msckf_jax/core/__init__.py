"""The jitted filter, pure JAX over state pytrees: no files, no OpenCV, no command line.

`geometry` (rotations), `linalg` (small SPD solves), `state` (the pytrees and the per-frame
plan and report), `ins` (mechanization, error model, propagation), `augment` (clones),
`triangulate`, `update` (null-space update, ZUPT), `window` (marginalization, track table),
`camera` (lens models), `filter` (`make_filter`: ``init`` / ``propagate`` / ``on_frame`` /
``frame``),
`xla` (`jit` with the XLA options the programs compile with).
Imports only `msckf_jax.config`, `msckf_jax.errors` and itself (import-linter holds this).
"""
