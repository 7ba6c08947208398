"""``python -m msckf_jax COMMAND ...``: the same as the ``msckf-jax`` command."""

from msckf_jax.cli import entry

entry()
