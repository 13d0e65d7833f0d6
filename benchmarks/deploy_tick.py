"""Per-tick latency of the light runtime (onnxruntime) against torch, side by side in one run.

One decision tick of a control loop at batch 1: pi^H's chunk (``chunk``), and the adaptive
executor's decision inputs V_o and V_c plus the chunk (``adaptive``: three networks). The
two backends alternate in blocks of ``--block`` ticks on the same observations, so the
machine's drift hits both alike; prints the median microseconds per tick of each and the
ratio torch / onnx (> 1: the ONNX runtime is faster). Networks: the humanoid's shapes
(60 -> 5 x 256 -> H x 21, the ALLSTEPS softsign trunk with a tanh mean; V_o and V_c
5 x 256 ReLU), random weights -- latency depends on shape, not on training.

Run: python benchmarks/deploy_tick.py [--H 6] [--blocks 40] [--block 200]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from chunkrl.deploy.runtime import OnnxBundle


def build(tmp: Path, H: int):
    from chunkrl.deploy.export import _Clipped, _export, _Flat, _Raw
    from chunkrl.nets import atomic_write_json, mlp
    from chunkrl.policies.chunk_policy import ChunkPolicy

    torch.manual_seed(0)
    policy = ChunkPolicy(60, 21, H, (256,) * 5, -np.ones(21), np.ones(21),
                         ("softsign",) * 3 + ("relu",) * 2, "tanh").eval()
    v_o, v_c = mlp(60, (256,) * 5, 1).eval(), mlp(60, (256,) * 5, H).eval()
    probe = np.random.default_rng(0).standard_normal((8, 60)).astype(np.float32)
    nets = {"chunk_policy": _Clipped(_Raw(policy), -np.ones(21), np.ones(21), (H, 21)),
            "expert_value": _Flat(v_o), "chunked_value": v_c}
    files = {}
    for name, net in nets.items():
        files[name] = f"{name}.onnx"
        _export(net, 60, tmp / files[name], probe)
    atomic_write_json(tmp / "manifest.json", {"format": "chunkrl-onnx-1", "obs_dim": 60, "act_dim": 21, "H": H,
                                              "files": files, "sources": {}})
    return policy, v_o, v_c


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--H", type=int, default=6)
    p.add_argument("--blocks", type=int, default=40)
    p.add_argument("--block", type=int, default=200)
    args = p.parse_args()
    torch.set_num_threads(1)  # as the CLI runs small MLPs (cli.py: one thread is fastest here)
    with tempfile.TemporaryDirectory() as d:
        policy, v_o, v_c = build(Path(d), args.H)
        bundle = OnnxBundle(d, threads=1)

        @torch.no_grad()
        def torch_chunk(o):
            return policy.predict_chunk(o)

        @torch.no_grad()
        def torch_adaptive(o):
            x = torch.as_tensor(o)
            return float(v_o(x)[0, 0]), v_c(x).numpy(), policy.predict_chunk(o)

        def onnx_adaptive(o):
            return float(bundle.v_o(o)[0]), bundle.v_c(o), bundle.chunk(o)

        obs = np.random.default_rng(1).standard_normal((args.block, 1, 60)).astype(np.float32)
        np.testing.assert_allclose(bundle.chunk(obs[0]), torch_chunk(obs[0]), atol=1e-5)
        cases = {"chunk": (torch_chunk, bundle.chunk), "adaptive": (torch_adaptive, onnx_adaptive)}
        for name, (t_fn, o_fn) in cases.items():
            times = {"torch": [], "onnx": []}
            for _ in range(args.blocks):
                for label, fn in (("torch", t_fn), ("onnx", o_fn)):
                    t0 = time.perf_counter()
                    for o in obs:
                        fn(o)
                    times[label].append((time.perf_counter() - t0) / args.block * 1e6)
            t, o = np.median(times["torch"]), np.median(times["onnx"])
            print(f"{name:9s} H={args.H}: torch {t:7.1f} us/tick, onnxruntime {o:7.1f} us/tick, "
                  f"ratio torch/onnx {t / o:.2f} ({args.blocks} alternating blocks of {args.block} ticks)")


if __name__ == "__main__":
    main()
