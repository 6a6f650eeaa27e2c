"""PCA (+ whitening) of global descriptors, as a module stored in the model's state dict.

The thesis reduces 32K VGG16 NetVLAD vectors to 16K by PCA (Section 4.4);
Arandjelović et al. (2016) add whitening and a final L2 normalisation. The fit is
an exact eigendecomposition in float64: of the ``N x N`` Gram matrix when there
are fewer descriptors than dimensions (the usual case: a few thousand 16K/32K
vectors, where a ``D x D`` covariance would be 1-4 GiB), else of the covariance.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semloc.errors import SemlocInputError

PCAMethod = Literal["auto", "gram", "covariance"]


class PCAProjection(nn.Module):
    """``x -> L2normalise(W (x - mean) / sqrt(eigenvalues + eps))`` for ``(B, d_in)`` inputs.

    Buffers: ``mean`` (d_in,), ``components`` (d_out, d_in) with orthonormal rows,
    largest variance first, and ``eigenvalues`` (d_out,) (the variances along them).
    The division is applied only with ``whiten``. Build it with :func:`fit_pca`;
    the constructor only allocates, so that a saved state dict can be loaded.
    """

    mean: Tensor  # buffers
    components: Tensor
    eigenvalues: Tensor

    def __init__(self, d_in: int, d_out: int, whiten: bool = True, eps: float = 1e-12) -> None:
        super().__init__()
        self.d_in, self.d_out, self.whiten, self.eps = d_in, d_out, whiten, eps
        self.register_buffer("mean", torch.zeros(d_in))
        self.register_buffer("components", torch.zeros(d_out, d_in))
        self.register_buffer("eigenvalues", torch.ones(d_out))

    def transform(self, x: Tensor) -> Tensor:
        """Projected (and whitened) coordinates, before the final L2 normalisation."""
        y = (x - self.mean) @ self.components.T
        return y / torch.sqrt(self.eigenvalues + self.eps) if self.whiten else y

    def forward(self, x: Tensor) -> Tensor:
        return F.normalize(self.transform(x), dim=1)


def _covariance_eigh(centred: Tensor, dim: int) -> tuple[Tensor, Tensor]:
    """Top ``dim`` (eigenvalues, components (dim, D)) of the D x D sample covariance."""
    cov = centred.T @ centred / (centred.shape[0] - 1)
    values, vectors = torch.linalg.eigh(cov)
    return values.flip(0)[:dim], vectors.flip(1)[:, :dim].T


def _gram_eigh(centred: Tensor, dim: int) -> tuple[Tensor, Tensor]:
    """Same result from the N x N Gram matrix G = X X^T.

    If G u = s u then X^T u / sqrt(s) is a unit eigenvector of X^T X with the same
    eigenvalue s, so the covariance eigenvalues are s / (N - 1).
    """
    values, vectors = torch.linalg.eigh(centred @ centred.T)
    values, vectors = values.flip(0)[:dim], vectors.flip(1)[:, :dim]
    components = (centred.T @ vectors) / torch.sqrt(
        values.clamp_min(torch.finfo(values.dtype).tiny)
    )
    return values / (centred.shape[0] - 1), components.T


def _canonical_signs(components: Tensor) -> Tensor:
    """Flip each component so that its largest-magnitude entry is positive (as sklearn's
    svd_flip): eigenvectors are defined up to sign, this makes every method agree."""
    peak = components.gather(1, components.abs().argmax(1, keepdim=True))
    return components * torch.sign(peak)


def fit_pca(
    descriptors: Tensor,
    dim: int,
    whiten: bool = True,
    method: PCAMethod = "auto",
    eps: float = 1e-12,
) -> PCAProjection:
    """Fit PCA on ``(N, D)`` descriptors and return a ``D -> dim`` :class:`PCAProjection`.

    ``method="auto"`` uses the Gram matrix when ``N < D`` and the covariance
    otherwise; both give the same projection. ``dim`` may be at most
    ``min(N - 1, D)`` (centring removes one degree of freedom), and the data must
    really vary along ``dim`` directions.
    """
    if descriptors.ndim != 2:
        raise SemlocInputError(f"PCA: expected (N, D) descriptors, got shape {descriptors.shape}")
    n, d = descriptors.shape
    if not 1 <= dim <= min(n - 1, d):
        raise SemlocInputError(
            f"PCA dim {dim} is not possible with N={n} descriptors of D={d}: "
            f"it must be in 1..min(N - 1, D) = {min(n - 1, d)}"
        )
    if method not in ("auto", "gram", "covariance"):
        raise SemlocInputError(f"PCA method {method!r}: expected auto, gram or covariance")
    x = descriptors.detach().to(torch.float64)
    mean = x.mean(0)
    use_gram = method == "gram" or (method == "auto" and n < d)
    values, components = (_gram_eigh if use_gram else _covariance_eigh)(x - mean, dim)
    if values[-1] <= values[0] * 1e-10:
        rank = int((values > values[0] * 1e-10).sum())
        raise SemlocInputError(f"PCA dim {dim}: the descriptors span only {rank} dimensions")
    pca = PCAProjection(d, dim, whiten=whiten, eps=eps).to(descriptors.device)
    pca.mean.copy_(mean)
    pca.components.copy_(_canonical_signs(components))
    pca.eigenvalues.copy_(values)
    return pca
