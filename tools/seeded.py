"""Seeded weights that ria reproduces exactly (src/models/seeded.rs is the same function).

For each state_dict entry: seed = FNV-1a 64 of its name's UTF-8 bytes; the i-th value
(row-major) comes from u_i = uniform(seed, i) in [0, 1), SplitMix64-based, computed in
float64 and rounded to float32:
  ...running_mean: 0.2(2u-1); ...running_var: 0.5+u; ...num_batches_tracked: 0
  a batchnorm's weight (its sibling running_mean exists): 0.75+0.5u; its bias: 0.2(2u-1)
  any other entry of rank >= 2: (2u-1) sqrt(3/fan_in), fan_in = prod(shape[1:])
  any other rank-1 entry: 0.1(2u-1)
"""
import numpy as np

MASK = (1 << 64) - 1
GAMMA = 0x9E3779B97F4A7C15
C1 = 0xBF58476D1CE4E5B9
C2 = 0x94D049BB133111EB
INDEX_MIX = 0xD1B54A32D192ED03


def splitmix64_scalar(z: int) -> int:
    z = (z + GAMMA) & MASK
    z = ((z ^ (z >> 30)) * C1) & MASK
    z = ((z ^ (z >> 27)) * C2) & MASK
    return z ^ (z >> 31)


def splitmix64(z: np.ndarray) -> np.ndarray:
    """Vectorized SplitMix64 finalizer on uint64 (numpy wraps on overflow)."""
    with np.errstate(over="ignore"):
        z = z + np.uint64(GAMMA)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(C1)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(C2)
        return z ^ (z >> np.uint64(31))


def uniform(seed: int, n: int) -> np.ndarray:
    """u(seed, i) for i in 0..n, exactly as ria_kernels::dropout::uniform."""
    i = np.arange(n, dtype=np.uint64)
    with np.errstate(over="ignore"):
        bits = splitmix64(np.uint64(splitmix64_scalar(seed)) ^ (i * np.uint64(INDEX_MIX)))
    return (bits >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def fnv1a64(data: bytes) -> int:
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & MASK
    return h


def seeded_values(name: str, shape, is_batchnorm: bool) -> np.ndarray:
    n = int(np.prod(shape)) if len(shape) else 1
    u = uniform(fnv1a64(name.encode("utf-8")), n)
    leaf = name.rsplit(".", 1)[-1]
    if leaf == "running_mean":
        v = 0.2 * (2.0 * u - 1.0)
    elif leaf == "running_var":
        v = 0.5 + u
    elif leaf == "num_batches_tracked":
        v = np.zeros(n)
    elif leaf == "weight" and is_batchnorm:
        v = 0.75 + 0.5 * u
    elif leaf == "bias" and is_batchnorm:
        v = 0.2 * (2.0 * u - 1.0)
    elif len(shape) >= 2:
        fan_in = int(np.prod(shape[1:]))
        v = (2.0 * u - 1.0) * np.sqrt(3.0 / max(fan_in, 1))
    else:
        v = 0.1 * (2.0 * u - 1.0)
    return v.reshape(shape)


def seeded_state_dict(module, prefix: str = ""):
    """The module's state_dict with every entry replaced by its seeded values.
    `prefix` is prepended to names when seeding (e.g. "encoder." for a bare backbone)."""
    import torch

    sd = module.state_dict()
    out = {}
    for key, t in sd.items():
        name = prefix + key
        parent = name.rsplit(".", 1)[0]
        is_bn = (parent + ".running_mean")[len(prefix):] in sd
        values = seeded_values(name, tuple(t.shape), is_bn)
        out[key] = torch.from_numpy(values.astype(np.float32)).to(t.dtype) if t.is_floating_point() else torch.zeros_like(t)
    return out


def seeded_tensor(name: str, shape, scale: float) -> np.ndarray:
    """A seeded test input: (2u-1)*scale, as ria's models::seeded::seeded_tensor."""
    n = int(np.prod(shape))
    u = uniform(fnv1a64(name.encode("utf-8")), n)
    return ((2.0 * u - 1.0) * scale).reshape(shape)
