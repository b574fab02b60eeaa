"""Figures (matplotlib, Agg backend)."""

from .figures import plot_errors as plot_errors
from .figures import plot_estimates as plot_estimates
from .figures import plot_lyapunov as plot_lyapunov
from .figures import plot_positions as plot_positions
from .figures import plot_speeds as plot_speeds
from .figures import plot_states as plot_states
from .figures import plot_torques as plot_torques
