import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")  # headless offscreen rendering (Debian libegl-mesa0)

import numpy as np
import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def script():
    """``script(name)``: the module of scripts/NAME.py (the scripts are not a package)."""
    import importlib.util
    from pathlib import Path

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture
def train_expert_overrides(monkeypatch):
    """``run(argv)`` runs the CLI with a stand-in for ppo.train_expert (from then on) and returns the
    overrides it was passed (those not None), without training."""
    from chunkrl.cli import main
    from chunkrl.experts import ppo

    got = {}

    class Called(Exception):
        pass

    def fake(cfg, out, resume=False, progress=True, total_timesteps=None, **overrides):
        got.update({k: v for k, v in overrides.items() if v is not None})
        raise Called

    def run(argv: list[str]) -> dict:
        monkeypatch.setattr(ppo, "train_expert", fake)
        got.clear()
        with pytest.raises(Called):
            main(argv)
        return dict(got)

    return run
