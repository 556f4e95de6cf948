"""ria's post-hoc attributions against Captum's on the PyTorch reference model, and
ria's grounding figures against Quantus's metrics on the same maps and masks.

The reference model is tools/reference_model.py with the weights read from the same
safetensors file; the target of each word is its log-probability with the sentence ria
wrote teacher-forced, as in src/attribution.rs. Captum runs the model in float32 and,
as the yardstick, in float64: ria agrees when its distance from the float64 result is
within the bound float32 rounding explains (SEED_FACTOR, KINKS below). This needs torch, captum and quantus; it
is skipped without them, unless RIA_CAPTUM=1 (tools/python_test.sh --captum), where
their absence fails.
"""

import importlib
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import ria
from test_ria import IMAGE, ROOT, WEIGHTS


def need(name):
    if os.environ.get("RIA_CAPTUM") == "1":
        return importlib.import_module(name)
    return pytest.importorskip(name)


torch = need("torch")
captum_attr = need("captum.attr")
quantus = need("quantus")
safetensors_torch = need("safetensors.torch")
sys.path.insert(0, str(ROOT / "tools"))
import reference_model  # noqa: E402

# ria and PyTorch float32 each stray from the float64 result by rounding, measured per
# word as ‖a − a64‖₂ / ‖a64‖₂. Two parts bound it:
#   - the seed: ∂ log p_t / ∂ logits = e_t − p is 1 − p_t at the chosen word, which
#     float32 holds to u = 2⁻²⁴ absolutely, so a confident word's attributions carry
#     a relative error of about u / (1 − p_t) (measured: at most 8 u / (1 − p_t));
#   - kinks: a ReLU6 whose input float32 puts on the other side of 0 or 6 at one point of
#     an integrated-gradients path moves a few pixels' attributions (measured: 3.5e-4).
SEED_FACTOR = 16.0
KINKS = 1e-3
U = 2.0**-24
IG_STEPS = 16


@pytest.fixture(scope="module")
def model():
    return ria.load(str(WEIGHTS))


@pytest.fixture(scope="module")
def nets(model):
    """The reference model in float32 and float64, the checkpoint's tensors loaded."""
    torch.manual_seed(0)
    net = reference_model.RiaModel(model.config)
    net.load_state_dict(safetensors_torch.load_file(str(WEIGHTS)), strict=True)
    net.eval()
    wide = reference_model.RiaModel(model.config).double()
    wide.load_state_dict(net.state_dict(), strict=True)
    wide.eval()
    return net, wide


def word_target(net, model, tokens, t):
    """The word t's log-probability, the sentence teacher-forced, for a batch of frames."""
    sos = model.config["tokens"].index("<SOS>")
    fed = torch.tensor([sos] + tokens[:-1]).unsqueeze(1)

    def f(images):
        logits, _ = net(images, fed.expand(-1, images.shape[0]))
        return torch.log_softmax(logits[t], dim=-1)[:, tokens[t]]

    return f


def captum_attributions(net, model, a, method, dtype):
    x = torch.tensor(a["input"], dtype=dtype)
    out = []
    for t in range(len(a["tokens"])):
        f = word_target(net, model, a["tokens"], t)
        if method == "gradcam":
            got = captum_attr.LayerGradCam(f, net.encoder).attribute(x, relu_attributions=True)[0, 0]
        elif method == "input_x_gradient":
            got = captum_attr.InputXGradient(f).attribute(x)[0]
        else:
            baseline = torch.tensor(a["baseline"], dtype=dtype)
            ig = captum_attr.IntegratedGradients(f)
            got = ig.attribute(x, baselines=baseline, n_steps=IG_STEPS, method="riemann_middle")[0]
        out.append(got.detach().numpy().astype(np.float64))
    return out


def relative(a, exact):
    return float(np.linalg.norm(np.asarray(a, np.float64) - exact) / np.linalg.norm(exact))


def bar(log_prob):
    return KINKS + SEED_FACTOR * U / max(1.0 - np.exp(log_prob), U)


@pytest.mark.parametrize("method", ["gradcam", "input_x_gradient", "integrated_gradients"])
def test_ria_gives_captums_attributions(model, nets, method):
    net, wide = nets
    a = model.attributions(str(IMAGE), method, ig_steps=IG_STEPS)
    log_probs = model.explain(str(IMAGE))["log_probs"]
    narrow = captum_attributions(net, model, a, method, torch.float32)
    exact = captum_attributions(wide, model, a, method, torch.float64)
    assert len(a["attributions"]) == len(exact) == len(a["words"]) == len(log_probs) > 1
    report = []
    for t, (r, n, e) in enumerate(zip(a["attributions"], narrow, exact)):
        assert r.shape == e.shape, (method, t, r.shape, e.shape)
        ria_err, torch_err = relative(r, e), relative(n, e)
        report.append(f"{a['words'][t]} {ria_err:.1e} (torch {torch_err:.1e}, bar {bar(log_probs[t]):.1e})")
        assert ria_err <= bar(log_probs[t]), (method, report[-1])
    print(f"\n{method}, ria against float64 per word:", "; ".join(report))


def test_the_bar_tells_a_wrong_method_apart(model, nets):
    """A planted fault: Captum's left Riemann sum for the midpoint rule ria uses, at the
    same step count, misses the bar on most words (the bar is not vacuous)."""
    _, wide = nets
    a = model.attributions(str(IMAGE), "integrated_gradients", ig_steps=IG_STEPS)
    log_probs = model.explain(str(IMAGE))["log_probs"]
    x, baseline = torch.tensor(a["input"], dtype=torch.float64), torch.tensor(a["baseline"], dtype=torch.float64)
    missed = 0
    for t, r in enumerate(a["attributions"]):
        ig = captum_attr.IntegratedGradients(word_target(wide, model, a["tokens"], t))
        left = ig.attribute(x, baselines=baseline, n_steps=IG_STEPS, method="riemann_left")[0].numpy()
        missed += relative(r, left) > bar(log_probs[t])
    assert missed >= 0.8 * len(a["attributions"]), (missed, len(a["attributions"]))


def upsampled(cell_map, height, width):
    """A cell map spread evenly over each cell's pixels, cells laid over the frame as
    src/data/masks.rs lays them (rows ⌊i·H/h⌋ … ⌊(i+1)·H/h⌋)."""
    gh, gw = cell_map.shape
    out = np.zeros((height, width))
    for i in range(gh):
        y0, y1 = i * height // gh, (i + 1) * height // gh
        for j in range(gw):
            x0, x1 = j * width // gw, (j + 1) * width // gw
            out[y0:y1, x0:x1] = cell_map[i, j] / ((y1 - y0) * (x1 - x0))
    return out


def cell_overlap(mask, gh, gw):
    """Whether each cell holds any pixel of the mask (its share > 0)."""
    height, width = mask.shape
    out = np.zeros((gh, gw))
    for i in range(gh):
        for j in range(gw):
            cell = mask[i * height // gh : (i + 1) * height // gh, j * width // gw : (j + 1) * width // gw]
            out[i, j] = float(cell.any())
    return out


def test_quantus_grounds_ria_maps_as_the_audit_does(model, tmp_path):
    from PIL import Image  # noqa: PLC0415
    from test_ria import cli  # noqa: PLC0415

    data = tmp_path / "scenes"
    cli("generate", "--out", str(data), "--count", "60", "--seed", "11")
    report = ria.audit(
        model, str(data), count=9, batch_size=1, methods_count=0, sanity_count=0, road_count=0, bootstrap=0
    )
    # Bit r of a mask pixel marks the r-th of the paper's six reasons (src/data/masks.rs).
    six = [
        "obstacles on the left lane",
        "no lane on the left",
        "solid line on the left",
        "obstacles on the right lane",
        "no lane on the right",
        "solid line on the right",
    ]
    bit = {reason: k for k, reason in enumerate(six)}
    maps, masks_px, masks_cell, audited = [], [], [], []
    for frame in report["per_image"]:
        stem = Path(frame["file_name"]).stem
        e = model.explain(str(data / "lastframe" / "data" / frame["file_name"]))
        assert e["sentence"] == frame["sentence"], stem
        by_reason = {r["reason"]: r["map"] for r in e["reason_maps"]}
        mask_bits = np.asarray(Image.open(data / "masks" / f"{stem}.png"))
        for r in frame["reasons"]:
            if r.get("pointing") is None:
                continue
            m = by_reason[r["reason"]].astype(np.float64)
            mask = (mask_bits >> bit[r["reason"]]) & 1
            maps.append(m)
            masks_px.append(mask)
            masks_cell.append(cell_overlap(mask, *m.shape))
            audited.append((r["pointing"], r["mass"]))
    assert len(audited) >= 5, "too few grounded reasons to compare"
    height, width = masks_px[0].shape
    a_px = np.stack([upsampled(m, height, width) for m in maps])[:, None]
    s_px = np.stack(masks_px)[:, None].astype(np.float64)
    x_px = np.zeros((len(maps), 3, height, width))
    mass = quantus.RelevanceMassAccuracy(disable_warnings=True, normalise=False, abs=False)(
        model=None, x_batch=x_px, y_batch=np.zeros(len(maps), int), a_batch=a_px, s_batch=s_px
    )
    gh, gw = maps[0].shape
    a_cell = np.stack(maps)[:, None]
    s_cell = np.stack(masks_cell)[:, None]
    x_cell = np.zeros((len(maps), 3, gh, gw))
    pointing = quantus.PointingGame(disable_warnings=True, normalise=False, abs=False)(
        model=None, x_batch=x_cell, y_batch=np.zeros(len(maps), int), a_batch=a_cell, s_batch=s_cell
    )
    for (p, m), qp, qm in zip(audited, pointing, mass):
        assert bool(qp) == p
        assert qm == pytest.approx(m, rel=1e-6, abs=1e-9)
    g = report["grounding"]
    assert g["count"] == len(audited)
    assert float(np.mean(pointing)) == pytest.approx(g["pointing"], abs=1e-12)
    assert float(np.mean(mass)) == pytest.approx(g["mass"], rel=1e-6)
