"""The Gaussian RBF basis of the adaptive controller."""

from .basis import GaussianBasis as GaussianBasis
from .basis import gaussian_basis as gaussian_basis
