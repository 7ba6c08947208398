"""Affine patch alignment of tracks against their templates (S3.4, after KLT): inverse
compositional Gauss-Newton (Baker and Matthews 2004) on square patches, all tracks at once.

Frame-to-frame KLT matches each image against the previous one with a translation only, so the
small bias of every step (the patch deforms under perspective, the exposure changes) adds up:
on rendered flights, observations 40 frames old were 0.9 px (median) and 1.6-2.7 px (RMS) off
their points. Aligning the current image against the patch the track was born with (its
template), with a warp ``x -> uv + A x`` that absorbs the deformation and patches normalized to
zero mean and unit variance (gain and offset), removes the accumulation: 0.08-0.11 px median,
flat with age. Pixels are ``(u, v)``; ``x`` is the offset (px) from the patch centre in the
template's image.
"""

import functools
from typing import NamedTuple

import cv2
import numpy as np


class Templates(NamedTuple):
    """Per-track templates (N tracks, patches of ``side`` x ``side`` = K pixels)."""

    values: np.ndarray  # (N, K) float32, normalized to zero mean and unit variance
    grad_u: np.ndarray  # (N, K) float32, d values / du
    grad_v: np.ndarray  # (N, K) float32, d values / dv
    h_inv: np.ndarray  # (N, 6, 6) float32, inverse Gauss-Newton Hessian (damped) of the
    # parameters (du, dv, A00, A01, A10, A11)
    texture: np.ndarray  # (N,) float32, smallest eigenvalue of the Hessian over K


@functools.cache
def _offsets(side: int) -> np.ndarray:
    """Pixel offsets (side^2, 2) float32 (x, y) of a square patch from its centre, row-major
    (read-only)."""
    g = np.arange(side, dtype=np.float32) - np.float32((side - 1) / 2)
    offsets = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    offsets.flags.writeable = False
    return offsets


@functools.cache
def _moments(side: int, order: int = 1) -> np.ndarray:
    """Columns ``[1, x, y]`` (side^2, 3) float32 of the offsets, with ``order`` 2 also
    ``[x^2, x y, y^2]`` (side^2, 6) (read-only): a patch's values times them sum to the
    gradient of the warp's parameters (`_gradient`), products of its gradients times them to
    its Hessian (`make_templates`)."""
    x, y = _offsets(side).T
    columns = [np.ones(side * side, np.float32), x, y] + ([x * x, x * y, y * y] if order == 2
                                                          else [])
    moments = np.column_stack(columns)
    moments.flags.writeable = False
    return moments


def _gradient(grad_u: np.ndarray, grad_v: np.ndarray, error: np.ndarray, side: int):
    """``J^T error`` (N, 6) for the parameters (du, dv, A00, A01, A10, A11), ``J`` being
    ``[gu, gv, gu x, gu y, gv x, gv y]`` of the image gradients ``grad_u``, ``grad_v`` (N, K)."""
    su, sv = (grad_u * error) @ _moments(side), (grad_v * error) @ _moments(side)
    return np.column_stack([su[:, 0], sv[:, 0], su[:, 1], su[:, 2], sv[:, 1], sv[:, 2]])


def _sample(image: np.ndarray, uv: np.ndarray, A: np.ndarray, side: int) -> np.ndarray:
    """Bilinear samples (N, side^2) float32 of the uint8 ``image`` at ``uv + A x`` for each
    offset ``x`` of a ``side`` square patch: the maps are ``[uv, A] [1, x, y]^T``, one product."""
    if not len(uv):
        return np.zeros((0, side * side), np.float32)
    coefficients = np.concatenate([uv[:, :, None], A], axis=2).reshape(-1, 3)  # (2N, 3)
    maps = (coefficients @ _moments(side).T).reshape(len(uv), 2, -1)
    samples = cv2.remap(image, maps[:, 0], maps[:, 1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
    return samples.astype(np.float32)


def _centred(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``values`` (N, K) less their mean, and their standard deviation (N, 1), at
    least 1e-3."""
    centred = values - values.mean(axis=1, keepdims=True)
    return centred, np.maximum(np.sqrt((centred * centred).mean(axis=1, keepdims=True)), 1e-3)


def _normalized(values: np.ndarray) -> np.ndarray:
    """Rows of ``values`` (N, K) less their mean, over their standard deviation."""
    centred, std = _centred(values)
    return centred / std


def make_templates(image: np.ndarray, uv: np.ndarray, side: int) -> Templates:
    """Templates of the uint8 ``image`` at ``uv`` (N, 2) px, with their gradients by central
    differences over a patch one pixel wider."""
    n = len(uv)
    identity = np.broadcast_to(np.eye(2, dtype=np.float32), (n, 2, 2))
    wide = _sample(image, np.asarray(uv, np.float32), identity, side + 2)
    wide = wide.reshape(n, side + 2, side + 2)
    k = side * side
    centred, std = _centred(wide[:, 1:-1, 1:-1].reshape(n, k))  # one mean and std per patch
    scale = 1.0 / std
    gu = (0.5 * (wide[:, 1:-1, 2:] - wide[:, 1:-1, :-2])).reshape(n, k) * scale
    gv = (0.5 * (wide[:, 2:, 1:-1] - wide[:, :-2, 1:-1])).reshape(n, k) * scale
    hessian = _hessian(gu, gv, side)  # float32 throughout, as are the samples
    h_inv = np.linalg.inv(hessian + 1e-3 * np.eye(6, dtype=np.float32))
    texture = np.linalg.eigvalsh(hessian)[:, 0] / k
    return Templates(centred / std, gu, gv, h_inv, texture)


def _hessian(grad_u: np.ndarray, grad_v: np.ndarray, side: int) -> np.ndarray:
    """``J^T J`` (N, 6, 6) of ``J = [gu, gv, gu x, gu y, gv x, gv y]`` (`_gradient`): each
    entry a gradient product (``gu^2``, ``gu gv``, ``gv^2``) summed against a moment
    ``[1, x, y, x^2, x y, y^2]``."""
    moments = _moments(side, 2)
    uu, uv, vv = ((a * b) @ moments for a, b in ((grad_u, grad_u), (grad_u, grad_v),
                                                  (grad_v, grad_v)))

    def block(s):  # the 3x3 block [[1, x, y], [x, x^2, xy], [y, xy, y^2]] of a product's sums
        return np.stack([s[:, [0, 1, 2]], s[:, [1, 3, 4]], s[:, [2, 4, 5]]], axis=1)

    # parameter order (du, dv, A00, A01, A10, A11) = (u: 1, x, y) interleaved with (v: 1, x, y)
    order = [0, 3, 1, 2, 4, 5]
    full = np.block([[block(uu), block(uv)], [block(uv).transpose(0, 2, 1), block(vv)]])
    return full[:, order][:, :, order]


def _inverse_2x2(M: np.ndarray) -> np.ndarray:
    """Inverses (N, 2, 2) of ``M`` (N, 2, 2)."""
    det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
    adjugate = np.stack([M[:, 1, 1], -M[:, 0, 1], -M[:, 1, 0], M[:, 0, 0]], axis=-1)
    return (adjugate / det[:, None]).reshape(-1, 2, 2)


def singular_values_2x2(M: np.ndarray) -> np.ndarray:
    """Singular values (N, 2) of ``M`` (N, 2, 2), largest first."""
    det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
    half_sq = 0.5 * np.sum(M * M, axis=(1, 2))
    spread = np.sqrt(np.maximum(half_sq * half_sq - det * det, 0.0))
    return np.sqrt(np.stack([half_sq + spread, np.maximum(half_sq - spread, 0.0)], axis=-1))


def align(image: np.ndarray, templates: Templates, uv: np.ndarray, A: np.ndarray,
          iterations: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each template's patch found in the uint8 ``image``, starting from ``uv`` (N, 2) px and
    warps ``A`` (N, 2, 2), in ``iterations`` (at least 1) steps. Returns ``uv`` (N, 2) float32,
    ``A``, the normalized correlation (N,) of its template with the patch the last step
    started from, and that step's length (N,) px."""
    side = int(round(np.sqrt(templates.values.shape[1])))
    uv, A = np.asarray(uv, np.float32), np.asarray(A, np.float32)
    identity = np.eye(2, dtype=np.float32)
    for _ in range(iterations):
        patch = _normalized(_sample(image, uv, A, side))
        error = patch - templates.values
        gradient = _gradient(templates.grad_u, templates.grad_v, error, side)
        delta = np.matmul(templates.h_inv, gradient[..., None])[..., 0]
        # x -> uv + A x composed with the inverse of the template-side x -> d_uv + (I + d_A) x
        A = np.matmul(A, _inverse_2x2(identity + delta[:, 2:].reshape(-1, 2, 2)))
        shift = np.matmul(A, delta[:, :2, None])[..., 0]
        uv = uv - shift
    correlation = (patch * templates.values).mean(axis=1)
    return uv, A, correlation, np.linalg.norm(shift, axis=1)
