"""The Gaussian RBF basis of the adaptive controller."""

from .basis import GaussianBasis as GaussianBasis
