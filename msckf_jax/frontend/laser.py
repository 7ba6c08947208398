"""Motion compensation of a 2-D laser scan (LDS), seed end of S3.3 and DESIGN.md section 3.

Frames: ``L`` the laser (scan plane ``z_L = 0``), ``b`` the body (IMU); ``b0`` / ``L0`` at the
previous scan, ``b1`` / ``L1`` at the current one. The IMU predicts the body motion between
the scans as ``R_b0b1`` (current body to previous body) and ``p_b0b1`` (m, current body origin
in the previous body frame); the extrinsic is ``R_bL`` (laser to body) and ``p_bL`` (m, laser
origin in the body). A point fixed in the world then satisfies

    v^L0 = R_bL^T (R_b0b1 (R_bL v^L1 + p_bL) + p_b0b1 - p_bL),

which with ``p_bL = 0`` is the seed's ``v_pre^L = C_L^b^-1 C_c^p (C_L^b v_cur^L - t)`` with
``C_L^b = R_bL``, ``C_c^p = R_b0b1`` and ``t = -R_b1b0 p_b0b1`` (the previous body origin
in the current body frame, ``p_b1b0``).
"""

import jax
import jax.numpy as jnp


@jax.jit
def scan_to_previous(points_L1, R_b0b1, p_b0b1, R_bL, p_bL):
    """Current scan points ``points_L1`` (N, 2) m, in the previous laser frame: (N, 3) m.

    The third coordinate is the height above the previous scan plane (zero for motion in it).
    """
    v_L1 = jnp.concatenate([points_L1, jnp.zeros_like(points_L1[:, :1])], axis=1)
    v_b1 = v_L1 @ R_bL.T + p_bL
    v_b0 = v_b1 @ R_b0b1.T + p_b0b1
    return (v_b0 - p_bL) @ R_bL
