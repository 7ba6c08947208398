"""Host orchestration of the filter: frame planning and IMU chunking (`planning`), the starting
state (`initialization`), the frame loop with the frontend hand-off (`online`), compiled
`lax.scan` replay and `vmap` batches (`replay`), noise tuning (`tuning`), trajectory metrics
through evo (`evaluation`), Monte-Carlo consistency (`consistency`) and whole runs with their
files (`runs`)."""
