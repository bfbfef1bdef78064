"""Frames to files people watch: MP4 (imageio's ffmpeg plugin), GIF, and an animated image in
TensorBoard.

TensorBoard shows a video as an animated GIF in an image summary; torch's ``add_video``
makes that GIF through moviepy 1.x (``moviepy.editor``, gone in moviepy 2), so the GIF is
encoded here with imageio and written as the same summary.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

VIDEO_SUFFIXES = (".mp4", ".gif")


TITLE_PX = 16  # the title band above each frame (frame sizes stay multiples of 16)


def titled(frames: Sequence[np.ndarray], title: str) -> list[np.ndarray]:
    """``frames`` with a band above them naming what they show (run, model, setting, seed)."""
    from PIL import Image, ImageDraw, ImageFont

    if not frames:
        return []
    width = frames[0].shape[1]
    band = Image.new("RGB", (width, TITLE_PX), (255, 255, 255))
    ImageDraw.Draw(band).text((4, 2), title, fill=(20, 20, 20), font=ImageFont.load_default())
    top = np.asarray(band, dtype=np.uint8)
    return [np.concatenate([top, f], axis=0) for f in frames]


def write_frames(path: Path, frames: Sequence[np.ndarray], fps: float, title: str | None = None) -> Path:
    """``frames`` (H, W, 3 uint8) to ``path``: an MP4 (H.264) or a looping GIF, by suffix;
    ``title`` above them, if given."""
    import imageio.v2 as imageio

    path = Path(path)
    if title is not None:
        frames = titled(frames, title)
    if path.suffix.lower() == ".mp4":
        imageio.mimsave(path, list(frames), fps=fps, codec="libx264", quality=7, macro_block_size=16)
    elif path.suffix.lower() == ".gif":
        imageio.mimsave(path, list(frames), duration=1.0 / fps, loop=0)
    else:
        raise ValueError(f"{path}: a video file name must end in one of {VIDEO_SUFFIXES}")
    return path


def gif_bytes(frames: Sequence[np.ndarray], fps: float) -> bytes:
    import imageio.v2 as imageio

    buffer = io.BytesIO()
    imageio.mimsave(buffer, list(frames), format="GIF", duration=1.0 / fps, loop=0)
    return buffer.getvalue()


def tensorboard_video(writer, tag: str, frames: Sequence[np.ndarray], fps: float, step: int) -> None:
    """An animated-GIF image summary (what TensorBoard's Images tab plays) on a torch
    ``SummaryWriter``."""
    from tensorboard.compat.proto.summary_pb2 import Summary

    height, width = frames[0].shape[:2]
    image = Summary.Image(height=height, width=width, colorspace=3,
                          encoded_image_string=gif_bytes(frames, fps))
    writer.file_writer.add_summary(Summary(value=[Summary.Value(tag=tag, image=image)]), step)
    writer.flush()
