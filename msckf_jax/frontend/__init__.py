"""The visual frontend, host side (OpenCV): grid FAST detection (`features`), the IMU-predicted
KLT tracker (`prediction`, `tracker`), two-point RANSAC (`ransac`); and the seed's laser-scan
motion compensation (`laser`). The lens models it shares with the filter are in
`msckf_jax.core.camera`."""
