"""``rgb_array`` frames of a flight: top view of the path and the per-axis tracking error.

Drawn with matplotlib's Agg canvas directly (no ``pyplot``: no global figure state, no display),
imported on first use so that creating an environment does not load matplotlib. ``render_mode="human"``
shows the same frames in a pyplot window (:class:`FrameWindow`), with no other dependency.
"""

from __future__ import annotations

import numpy as np

WIDTH, HEIGHT, DPI = 720, 320, 100


def flight_frame(times: np.ndarray, positions: np.ndarray, targets: np.ndarray, target_path: np.ndarray,
                 tolerance: float, title: str, t_o_times=None, t_o_values=None) -> np.ndarray:
    """A ``(HEIGHT, WIDTH, 3)`` ``uint8`` image.

    Left: the x-y path of the quadrotor (``positions``, ``(n, 3)``) and of the target over the whole
    flight (``target_path``), with the current target as a dot. Right: ``|p - p_target|`` per axis
    against ``times`` on a log scale, the reach tolerance, and (when given) the ``t_o`` chosen at
    ``t_o_times`` as a step line on a second axis.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    times = np.asarray(times, float)
    positions = np.asarray(positions, float)
    targets = np.asarray(targets, float)
    finite = np.all(np.isfinite(positions), axis=1)
    times, positions, targets = times[finite], positions[finite], targets[finite]

    fig = Figure(figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI)
    canvas = FigureCanvasAgg(fig)
    path_ax, err_ax = fig.subplots(1, 2)
    path_ax.plot(target_path[:, 0], target_path[:, 1], "--", color="0.6", lw=1, label="target")
    if len(positions):
        path_ax.plot(positions[:, 0], positions[:, 1], color="C0", lw=1.5, label="quadrotor")
        path_ax.plot(positions[-1, 0], positions[-1, 1], "x", color="C0")
        path_ax.plot(targets[-1, 0], targets[-1, 1], "o", color="C3", ms=4)
    path_ax.set_aspect("equal", adjustable="datalim")
    path_ax.set_xlabel("x (m)")
    path_ax.set_ylabel("y (m)")
    path_ax.legend(loc="upper right", fontsize=7)
    path_ax.set_title(title, fontsize=8)

    if len(times) > 1:
        error = np.maximum(np.abs(positions - targets), 1e-6)
        for k, axis in enumerate("xyz"):
            err_ax.semilogy(times, error[:, k], lw=1, label=f"|e_{axis}|")
    else:
        err_ax.set_yscale("log")
        err_ax.set_ylim(1e-3, 10)
    err_ax.axhline(tolerance, color="k", lw=0.8, ls=":", label="tolerance")
    err_ax.set_xlabel("t (s)")
    err_ax.set_ylabel("error (m)")
    err_ax.legend(loc="lower left", fontsize=7)
    if t_o_times is not None and len(t_o_times):
        t_o_ax = err_ax.twinx()
        t_o_ax.step(t_o_times, t_o_values, where="post", color="C4", lw=1.2)
        t_o_ax.set_ylabel("t_o (s)", color="C4")
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


class FrameWindow:
    """A pyplot window that shows frames (``render_mode="human"``), opened at the first frame and
    again if the user closed it; pyplot is imported on first use."""

    def __init__(self, title: str):
        self.title = title
        self._figure = None
        self._image = None

    def show(self, frame: np.ndarray) -> None:
        """Draw ``frame`` (an ``(H, W, 3)`` image) and let the window process its events."""
        import matplotlib.pyplot as plt

        if self._figure is None or not plt.fignum_exists(self._figure.number):
            self._figure = plt.figure(self.title, figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI)
            axes = self._figure.add_axes((0.0, 0.0, 1.0, 1.0))
            axes.set_axis_off()
            self._image = axes.imshow(frame)
            plt.show(block=False)
        else:
            self._image.set_data(frame)
        self._figure.canvas.draw_idle()
        self._figure.canvas.flush_events()

    def close(self) -> None:
        if self._figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self._figure)
            self._figure = None
