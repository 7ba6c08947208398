"""``python -m msckf_jax COMMAND ...``: the same as the ``msckf-jax`` command."""

import sys

from msckf_jax.cli import main

sys.exit(main())
