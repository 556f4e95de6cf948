"""The Python package against the engine it wraps: the shipped weights' tensors read
back byte for byte from the safetensors file itself, and an explanation against what
`ria explain` prints and `ria trace` records for the same image."""

import json
import os
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

import ria

ROOT = Path(__file__).resolve().parents[3]
WEIGHTS = ROOT / "weights" / "demo.safetensors"
IMAGE = ROOT / "fuzz" / "seeds" / "image" / "seed-synthetic.jpg"


def read_safetensors(path):
    """A safetensors file read by hand: the header, then each tensor's bytes."""
    data = path.read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    meta = header.pop("__metadata__", {})
    body = data[8 + n :]
    dtypes = {"F32": np.float32, "F64": np.float64, "I64": np.int64}
    tensors = {}
    for name, t in header.items():
        lo, hi = t["data_offsets"]
        tensors[name] = np.frombuffer(body[lo:hi], dtype=dtypes[t["dtype"]]).reshape(t["shape"])
    return tensors, meta


def cli(*args):
    """The engine's own command line, built by cargo from the same source tree."""
    exe = os.environ.get("RIA_BIN") or str(ROOT / "target" / "release" / "ria")
    if not Path(exe).exists():
        subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    return subprocess.run([exe, *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout


@pytest.fixture(scope="module")
def model():
    return ria.load(str(WEIGHTS))


def test_parameters_are_the_files_tensors_with_pytorch_names(model):
    tensors, meta = read_safetensors(WEIGHTS)
    params = model.named_parameters()
    assert "decoder.lstm.weight_ih" in params and "decoder.out.bias" in params
    cfg = model.config
    d, de = cfg["hidden"], cfg["embed"]
    assert params["decoder.lstm.weight_ih"].shape == (4 * d, d + de)
    assert params["decoder.lstm.weight_ih"].dtype == np.float32
    float_names = {n for n, t in tensors.items() if t.dtype == np.float32}
    assert float_names <= set(params), float_names - set(params)
    for name in float_names:
        assert params[name].shape == tensors[name].shape, name
        assert params[name].tobytes() == tensors[name].tobytes(), name
    # A copy: changing it leaves the model as it was.
    params["decoder.out.bias"][:] = 0
    assert model.named_parameters()["decoder.out.bias"].tobytes() == tensors["decoder.out.bias"].tobytes()
    assert json.loads(meta["ria.model"]) == cfg


def test_an_explanation_is_what_the_command_line_writes(model, tmp_path):
    e = model.explain(str(IMAGE))
    printed = cli("explain", str(IMAGE), "--weights", str(WEIGHTS), "--out", str(tmp_path / "report"))
    line = f"{IMAGE}: {e['sentence']} → {', '.join(e['actions']) or 'no restriction'}"
    assert line in printed.splitlines(), printed
    assert (e["warning"] is not None) == (f"{IMAGE}: " + str(e["warning"]) in printed), (e["warning"], printed)
    n = len(e["words"])
    assert n == len(e["attention"]) == len(e["log_probs"]) and n > 1
    assert e["words"][-1] == "<EOS>"
    assert all(lp <= 0.0 for lp in e["log_probs"])
    # Every word's map, bit for bit, is the attention `ria trace` records at its step.
    trace = tmp_path / "trace.safetensors"
    cli("trace", "--weights", str(WEIGHTS), "--image", str(IMAGE), "--out", str(trace))
    traced, _ = read_safetensors(trace)
    gh, gw = e["attention"][0].shape
    for t, a in enumerate(e["attention"]):
        assert a.dtype == np.float32 and a.shape == (gh, gw)
        assert abs(float(a.sum(dtype=np.float64)) - 1.0) < 1e-5
        assert a.tobytes() == traced[f"decoder.step{t}.attention"].reshape(gh, gw).tobytes(), t
    assert set(e["reasons"]) <= set(e["sentence"].replace(" ; ", ";").split(";"))


def test_an_array_and_its_file_give_the_same_explanation(model, tmp_path):
    # PNG, whose decoders agree to the bit (JPEG decoders differ in their IDCT: PIL's
    # pixels are not ria's).
    from PIL import Image  # noqa: PLC0415

    png = tmp_path / "frame.png"
    Image.open(IMAGE).convert("RGB").save(png)
    rgb = np.asarray(Image.open(png))
    a, b = model.explain(rgb), model.explain(str(png))
    assert a["sentence"] == b["sentence"] and a["log_probs"] == b["log_probs"]
    assert a["words"] == b["words"] and a["reasons"] == b["reasons"]
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a["attention"], b["attention"]))
    assert model.explain(rgb, beam=3)["sentence"]


def test_bad_input_raises_the_exception_python_expects(model, tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        ria.load(str(tmp_path / "missing.safetensors"))
    with pytest.raises(FileNotFoundError):
        model.explain(str(tmp_path / "missing.jpg"))
    not_weights = tmp_path / "x.safetensors"
    not_weights.write_bytes(b"\x05\x00\x00\x00\x00\x00\x00\x00hello")
    with pytest.raises(ValueError):
        ria.load(str(not_weights))
    with pytest.raises(ValueError, match="H×W×3"):
        model.explain(np.zeros((32, 32, 4), dtype=np.uint8))
    with pytest.raises(ValueError, match="beam"):
        model.explain(str(IMAGE), beam=0)


def test_post_hoc_maps_are_per_word_and_deterministic(model):
    e = model.explain(str(IMAGE))
    assert e["method"] == "attention"
    assert all(m.tobytes() == a.tobytes() for m, a in zip(e["maps"], e["attention"]))
    for method in ["gradcam", "input_x_gradient", "integrated_gradients"]:
        a = model.explain(str(IMAGE), method=method, ig_steps=4)
        b = model.explain(str(IMAGE), method=method, ig_steps=4)
        assert a["method"] == method and a["sentence"] == e["sentence"]
        assert len(a["maps"]) == len(e["words"])
        assert all(m.shape == e["attention"][0].shape and m.dtype == np.float32 for m in a["maps"])
        assert all(np.isfinite(m).all() for m in a["maps"])
        assert all(x.tobytes() == y.tobytes() for x, y in zip(a["maps"], b["maps"])), method
        # Not the attention under another name.
        assert any(m.tobytes() != att.tobytes() for m, att in zip(a["maps"], e["attention"])), method
    with pytest.raises(ValueError, match="method"):
        model.explain(str(IMAGE), method="saliency")
