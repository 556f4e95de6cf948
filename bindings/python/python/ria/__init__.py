"""ria from Python: load a ria checkpoint and explain dash-cam frames, numpy in and out.

    import ria
    model = ria.load("weights/demo.safetensors")
    e = model.explain("frame.jpg")   # or an H×W×3 uint8 array
    e["sentence"], e["attention"][0].shape, e["reasons"], e["actions"], e["warning"]

Every number comes from the Rust engine (docs/python.md lists each call).
"""

from ._ria import Model, load  # noqa: F401

__all__ = ["Model", "load"]
