"""Animations: matplotlib frames written as GIF and MP4 (imageio, imageio-ffmpeg).

``write_animation(draw, n_frames, paths, fps)`` calls ``draw(ax, k)`` for every frame on
one reused figure, renders it to RGB and streams it to each writer (no frame list in
memory).  Files are written to temporary names and renamed when complete (a killed run
leaves no half-written animation).  MP4 frames are padded to even sizes (H.264's 4:2:0
needs them).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import MissingDependencyError
from .plot import pyplot


def _rgb(fig):
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def _even(img):
    h, w = img.shape[:2]
    return np.pad(img, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def write_animation(draw, n_frames, paths, fps=20, figsize=(6.4, 4.8), dpi=100, progress=None):
    """Write the frames ``draw(ax, k)``, k = 0..n_frames-1, to every path in ``paths``
    (``.gif`` and/or ``.mp4``); returns the written paths."""
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise MissingDependencyError("imageio", "anim", "animations (GIF and MP4)") from None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=figsize, dpi=dpi)
    paths = [Path(p) for p in paths]
    tmps = [p.with_name(f".{p.stem}.tmp{p.suffix}") for p in paths]
    writers = []
    try:
        for p, tmp in zip(paths, tmps):
            if p.suffix == ".gif":
                writers.append(imageio.get_writer(tmp, mode="I", duration=1000.0 / fps, loop=0))
            elif p.suffix == ".mp4":
                writers.append(imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps,
                                                  codec="libx264", macro_block_size=1,
                                                  ffmpeg_log_level="error"))
            else:
                raise ValueError(f"animation path {p}: expected .gif or .mp4")
        frames = range(n_frames) if progress is None else progress(range(n_frames))
        for k in frames:
            ax.clear()
            draw(ax, k)
            img = _rgb(fig)
            for p, w in zip(paths, writers):
                w.append_data(_even(img) if p.suffix == ".mp4" else img)
    finally:
        for w in writers:
            w.close()
        plt.close(fig)
    for p, tmp in zip(paths, tmps):
        os.replace(tmp, p)
    return paths
