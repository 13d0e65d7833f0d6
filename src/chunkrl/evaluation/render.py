"""Render a policy's episode offscreen: an MP4, or a filmstrip PNG of consecutive frames (Fig. 6.5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chunkrl.errors import ChunkRLError


def record_frames(env, executor, steps: int, seed: int) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    executor.reset()
    frames = [env.render()]
    for _ in range(steps - 1):
        obs, _, term, trunc, _ = env.step(executor.act(obs))
        frames.append(env.render())
        if term or trunc:
            break
    if frames[0] is None:
        raise ChunkRLError("this env does not render rgb_array frames")
    return frames


def filmstrip(frames: list[np.ndarray], columns: int, path: Path, label_every: int | None = None) -> Path:
    """Frames in rows of ``columns`` (Fig. 6.5: one chunk per row when columns = H)."""
    from PIL import Image

    h, w, _ = frames[0].shape
    rows = (len(frames) + columns - 1) // columns
    sheet = Image.new("RGB", (columns * w, rows * h), "white")
    for k, f in enumerate(frames):
        sheet.paste(Image.fromarray(f), ((k % columns) * w, (k // columns) * h))
    scale = min(1.0, 2400 / sheet.width)
    if scale < 1.0:
        sheet = sheet.resize((int(sheet.width * scale), int(sheet.height * scale)))
    sheet.save(path)
    return path


def write_mp4(frames: list[np.ndarray], fps: int, path: Path) -> Path:
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise ChunkRLError("MP4 output needs imageio and imageio-ffmpeg (pip install imageio imageio-ffmpeg); "
                           "or write a .png filmstrip") from None
    imageio.mimsave(path, frames, fps=fps, macro_block_size=8)
    return path
