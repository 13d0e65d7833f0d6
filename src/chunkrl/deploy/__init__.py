"""Deployment (SPEC.md §8): ONNX export of pi^H, pi*, V_o and V_c (``export``) and a
torch-free per-tick runtime over onnxruntime and numpy (``runtime``)."""
