"""The profile figure draws each layer's velocity at its tracks' mean height (z_mean_mm)."""
import numpy as np

from pipeline.report.figures import velocity_profile_plot


def test_points_are_drawn_at_the_mean_height():
    # truth: the heights passed in; a layer without a mean height falls back to its centre
    z = np.array([-1.5, -4.5, -7.5])
    z_mean = np.array([-1.2, -4.1, np.nan])
    fig = velocity_profile_plot(z, np.array([300.0, 200.0, 100.0]), np.array([2.0, 2.0, 2.0]), z_mean_mm=z_mean)
    ax = fig.axes[0]
    line = ax.containers[0].lines[0]  # the errorbar's markers
    np.testing.assert_allclose(line.get_ydata(), [-1.2, -4.1, -7.5])
    np.testing.assert_allclose(line.get_xdata(), [300.0, 200.0, 100.0])
    fig_c = velocity_profile_plot(z, np.array([300.0, 200.0, 100.0]), np.array([2.0, 2.0, 2.0]))
    np.testing.assert_allclose(fig_c.axes[0].containers[0].lines[0].get_ydata(), z)
