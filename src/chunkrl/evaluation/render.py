"""Render a policy's episode offscreen: an MP4, or a filmstrip PNG of consecutive frames (Fig. 6.5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chunkrl.errors import ChunkRLError


def record_frames(env, executor, steps: int, seed: int, every: int = 1, last: bool = False) -> list[np.ndarray]:
    """Frames of the episode reset with ``seed``: the state after control steps 0, every, 2 every, ...
    below ``steps`` (frame 0: the reset state); it stops early if the episode ends.

    ``last``: the episode's final ``steps`` control steps instead, the last frame its end (a
    fall, or the time limit): one pass without rendering finds the end, a second one from
    the same seed renders it, so the executor must act deterministically (checked)."""
    if steps < 1 or every < 1:
        raise ValueError(f"steps and every must be >= 1, got {steps}, {every}")
    if not last:
        frames, _ = _play(env, executor, seed, first=0, every=every, until=steps - 1)
    else:
        _, end = _play(env, executor, seed, first=None, every=every, until=None)
        start = max(0, end - (steps - 1))
        first = start + (end - start) % every  # so that the end's frame is among them
        frames, again = _play(env, executor, seed, first=first, every=every, until=None)
        if again != end:
            raise ChunkRLError(f"the episode ended at step {end}, then at {again} from the same seed: "
                               "--last needs a deterministic executor")
    if frames[0] is None:
        raise ChunkRLError("this env does not render rgb_array frames")
    return frames


def _play(env, executor, seed: int, first: int | None, every: int, until: int | None):
    """Run the seeded episode to its end or to step ``until``, rendering the state after
    steps ``first``, ``first + every``, ... (``first`` None: no frames). -> (frames, steps run)."""
    obs, _ = env.reset(seed=seed)
    executor.reset()
    frames = [env.render()] if first == 0 else []
    t = 0
    while until is None or t < until:
        obs, _, term, trunc, _ = env.step(executor.act(obs))
        t += 1
        if first is not None and t >= first and (t - first) % every == 0:
            frames.append(env.render())
        if term or trunc:
            break
    return frames, t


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
