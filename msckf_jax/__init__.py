"""msckf_jax: a differentiable, functional MSCKF for monocular visual-inertial odometry."""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
