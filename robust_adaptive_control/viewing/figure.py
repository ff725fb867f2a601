"""
A picture of a scene frame (matplotlib): what the Foxglove 3D panel shows, seen from above.

Drawn from the same :class:`.scene.SceneFrame` the live view sends, with the same colours
(:data:`.scene.COLOURS`), so the documentation's figure is the view's data.
"""

from __future__ import annotations

from collections.abc import Sequence
import math
from pathlib import Path

from robust_adaptive_control.viewing.scene import circle_points
from robust_adaptive_control.viewing.scene import COLOURS
from robust_adaptive_control.viewing.scene import SceneFrame


def _xy(points: Sequence[tuple[float, float]]) -> tuple[list[float], list[float]]:
    return [p[0] for p in points], [p[1] for p in points]


def draw_frames(frames: Sequence[SceneFrame], path: Path, title: str = '') -> Path:
    """
    Draw frames side by side (one panel each) into a PNG.

    :param frames: the frames, e.g. three moments of a run.
    :param path: the PNG to write (its folder is created).
    :param title: the figure's title.
    :return: ``path``.
    """
    import matplotlib

    matplotlib.use('Agg')
    from matplotlib import pyplot as plt

    fig, axes = plt.subplots(1, len(frames), figsize=(4.2 * len(frames), 4.4), squeeze=False)
    reach = max(_reach(frame) for frame in frames)
    for ax, frame in zip(axes[0], frames, strict=True):
        _draw(ax, frame, reach)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _reach(frame: SceneFrame) -> float:
    """Half the side of a square about the base that holds the frame (m)."""
    reach = max(math.hypot(*p) for p in frame.points)
    if frame.path is not None and frame.path.disc_radius is not None:
        reach = max(reach, frame.path.disc_radius)
    return reach + 0.1


def _draw(ax, frame: SceneFrame, reach: float) -> None:
    path = frame.path
    if path is not None and path.disc_radius is not None:
        ax.plot(*_xy(circle_points((0.0, 0.0), path.disc_radius)), color=COLOURS['disc'],
                lw=1.2, label='nonsingular disc')
    if path is not None and path.circle:
        role = 'accepted' if path.accepted else 'refused'
        ax.plot(*_xy(path.circle), color=COLOURS[role], lw=1.0, label='planned circle')
    if len(frame.trace) >= 2:
        ax.plot(*_xy(frame.trace), color=COLOURS['trace'], lw=1.6, label='tip trace')
    if frame.model_points:
        ax.plot(*_xy(frame.model_points), color=COLOURS['model'], lw=5, label='reference model')
    ax.plot(*_xy(frame.points), color=COLOURS['link'], lw=5, solid_capstyle='round', zorder=3)
    for i, p in enumerate(frame.points[:-1]):
        role = ('failed' if i in frame.failed else
                'passive' if i in frame.passive else 'actuated')
        ax.plot(*p, 'o', ms=9, color=COLOURS[role], zorder=4)
        if role != 'actuated':
            ax.annotate(f'{frame.joint_names[i]} ({role})', p, xytext=(6, 6),
                        textcoords='offset points', color=COLOURS[role], fontsize=8)
    ax.plot(*frame.tip, 'o', ms=5, color=COLOURS['tip'], zorder=5)
    if frame.target is not None:
        ax.plot(*frame.target, 'o', ms=6, mfc='none', color=COLOURS['target'], zorder=5,
                label='desired tip')
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect('equal')
    ax.grid(alpha=0.3)
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.set_title(f't = {frame.stamp_ns / 1e9:.2f} s', fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc='lower left', fontsize=7)
