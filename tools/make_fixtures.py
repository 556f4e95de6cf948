"""Writes the PyTorch fidelity fixtures under tests/fixtures/ (each well under 2 MB).

Run it from the repository root with a PyTorch installed outside the repo:
    python3 -m venv /tmp/peer && /tmp/peer/bin/pip install torch torchvision safetensors numpy
    /tmp/peer/bin/python tools/make_fixtures.py            # every fixture
    /tmp/peer/bin/python tools/make_fixtures.py dilated    # only the output-stride-16 encoders
    /tmp/peer/bin/python tools/make_fixtures.py precision  # only the f32-against-f64 fixture

Weights are not stored: both sides make them with the seeded generator (tools/seeded.py
here, src/models/seeded.rs in ria). Each fixture holds the inputs, PyTorch's outputs,
and (for the decoder fixtures) the gradients and one SGD and one Adam step.
"""
import copy
import json
import os
import sys

import numpy as np
import torch
import torchvision
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(__file__))
from reference_model import RiaModel, loss  # noqa: E402
from seeded import seeded_state_dict, seeded_tensor  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures")
IMAGE_SHAPE = (1, 3, 64, 96)
torch.use_deterministic_algorithms(True)
torch.set_num_threads(1)  # the same bits on every run


def f32(a):
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))


def save(name, tensors, metadata):
    path = os.path.join(OUT, name)
    save_file({k: v.detach().contiguous() for k, v in tensors.items()}, path, metadata=metadata)
    print(f"{path}: {os.path.getsize(path) / 1e6:.2f} MB, {len(tensors)} tensors")


def capture(modules):
    """Forward hooks that keep a copy of each named module's output."""
    outputs = {}
    for name, module in modules:
        module.register_forward_hook(lambda m, i, o, name=name: outputs.__setitem__(name, o.detach().clone()))
    return outputs


def forward_fixture(file, backbone, stages, config):
    backbone.load_state_dict(seeded_state_dict(backbone, prefix="encoder."), strict=True)
    backbone.eval()
    outputs = capture([(f"encoder.{n}", m) for n, m in stages])
    image = f32(seeded_tensor("input.image", IMAGE_SHAPE, 2.0))
    with torch.no_grad():
        run = backbone.features if hasattr(backbone, "features") else None
        if run is not None:
            run(image)
        else:
            x = backbone.maxpool(backbone.relu(backbone.bn1(backbone.conv1(image))))
            backbone.layer4(backbone.layer3(backbone.layer2(backbone.layer1(x))))
    tensors = {"input.image": image, **outputs}
    save(file, tensors, {"ria.encoder": json.dumps(config), "fixture.source": f"torch {torch.__version__}, torchvision {torchvision.__version__}"})


TOKENS = ["<NULL>", "<SOS>", "<EOS>", "<;>", "obstacles", "on", "the", "left", "lane", "right", "no", "solid"]


def decoder_fixture(file, cfg, training, last_block_prefixes, optimizer_prefixes, steps=5, batch=2):
    torch.manual_seed(0)
    model = RiaModel(cfg)
    model.load_state_dict(seeded_state_dict(model), strict=True)
    model.train(training)
    images = f32(seeded_tensor("input.images", (batch, 3, cfg["image_h"], cfg["image_w"]), 2.0))
    vocab = len(cfg["tokens"])
    words = torch.from_numpy((np.floor((seeded_tensor("input.words", (steps, batch), 0.5) + 0.5) * vocab)).astype(np.int64))
    targets = torch.from_numpy((np.floor((seeded_tensor("input.targets", (steps, batch), 0.5) + 0.5) * vocab)).astype(np.int64))
    targets[steps - 1, 0] = 0  # padding (<NULL>, the ignore index) at the end of the first sentence
    targets[steps - 2, 0] = 0
    logits, alphas = model(images, words)
    value = loss(logits, targets, ignore_index=0)
    value.backward()

    keep = lambda name, prefixes: any(name.startswith(p) for p in prefixes)  # noqa: E731
    tensors = {
        "input.images": images,
        "input.words": words,
        "input.targets": targets,
        "out.logits": logits,
        "out.attention": alphas,
        "out.loss": value.reshape(()),
    }
    params = dict(model.named_parameters())
    for name, p in params.items():
        if keep(name, ["decoder."] + last_block_prefixes):
            tensors[f"grad.{name}"] = p.grad
    for name, b in model.named_buffers():
        if name.startswith("encoder.bn1.") or name.startswith("encoder.features.0.1."):
            tensors[f"buffer.{name}"] = b.float() if b.dtype != torch.int64 else b

    # One step of each optimizer from the same parameters and gradients.
    saved = {n: (p.detach().clone(), p.grad.detach().clone()) for n, p in params.items()}
    for label, make in [
        ("sgd", lambda ps: torch.optim.SGD(ps, lr=0.01, momentum=0.9, weight_decay=5e-4)),
        ("adam", lambda ps: torch.optim.Adam(ps, lr=1e-3)),
    ]:
        with torch.no_grad():
            for n, p in params.items():
                p.copy_(saved[n][0])
                p.grad = saved[n][1].clone()
        make(list(params.values())).step()
        for n, p in params.items():
            if keep(n, optimizer_prefixes):
                tensors[f"{label}.{n}"] = p.detach().clone()
    meta = {
        "ria.model": json.dumps(cfg),
        "fixture.bn": "train" if training else "eval",
        "fixture.ignore_index": "0",
        "fixture.sgd": "lr 0.01 momentum 0.9 weight_decay 5e-4",
        "fixture.adam": "lr 1e-3 betas (0.9, 0.999) eps 1e-8",
        "fixture.source": f"torch {torch.__version__}",
    }
    save(file, tensors, meta)


def torchvision_backbone_fixture(file):
    """A torchvision MobileNetV2's own state_dict (names without "encoder.", with its
    classifier, num_batches_tracked as int64), as safetensors.torch writes it."""
    setting = [[t, c, 1, s] for t, c, n, s in [[1, 16, 1, 1], [6, 24, 2, 2], [6, 32, 3, 2], [6, 64, 4, 2], [6, 96, 3, 1], [6, 160, 3, 2], [6, 320, 1, 1]]]
    net = torchvision.models.mobilenet_v2(weights=None, width_mult=0.25, num_classes=10, inverted_residual_setting=setting)
    net.load_state_dict(seeded_state_dict(net, prefix="encoder."))
    path = os.path.join(OUT, file)
    save_file(net.state_dict(), path, metadata={"format": "pt"})
    print(f"{path}: {os.path.getsize(path) / 1e6:.2f} MB")


def dilate_mobilenet_v2(net):
    """Output stride 16 for torchvision's MobileNetV2, by the rule torchvision's
    `replace_stride_with_dilation` applies to ResNet (torchvision has no such option for
    MobileNetV2): the last stride-2 stage (features.14-16, c = 160) runs with stride 1,
    its first block's depthwise conv keeps dilation 1, every later depthwise conv
    (features.15-17) gets dilation 2 and padding 2. The weights are untouched."""
    net.features[14].conv[1][0].stride = (1, 1)
    for i in (15, 16, 17):
        dw = net.features[i].conv[1][0]
        assert dw.groups == dw.in_channels and dw.kernel_size == (3, 3)
        dw.dilation, dw.padding = (2, 2), (2, 2)
    return net


def dilated_fixtures():
    resnet = torchvision.models.resnet50(weights=None, replace_stride_with_dilation=[False, False, True])
    stages = [(n, getattr(resnet, n)) for n in ["conv1", "layer3"]]
    stages += [(f"layer4.{i}", resnet.layer4[i]) for i in range(3)] + [("layer4", resnet.layer4)]
    config = {"arch": "resnet50", "layers": [3, 4, 6, 3], "width": 64, "output_stride": 16}
    forward_fixture("resnet50_dilated_forward.safetensors", resnet, stages, config)

    mobilenet = dilate_mobilenet_v2(torchvision.models.mobilenet_v2(weights=None))
    stages = [(f"features.{i}", mobilenet.features[i]) for i in range(13, 19)]
    config = {"arch": "mobilenet_v2", "width": 1.0, "max_repeats": None, "output_stride": 16}
    forward_fixture("mobilenet_v2_dilated_forward.safetensors", mobilenet, stages, config)


SIX_TOKENS = ["<NULL>", "<SOS>", "<EOS>", "<;>", "obstacles", "on", "the", "left", "lane", "no", "solid", "line", "right"]


def decoder_runs(model, m64, steps, inputs=24):
    """The decoder alone on 24 more inputs (precision.input.0 ... 23): the f64 model's greedy
    words, and each step's f32 differences with the f32 decoder reading the rounded f64 features."""
    rel = lambda a, b: float((a.double() - b).abs().max() / b.abs().max())
    runs = []
    with torch.no_grad():
        for k in range(inputs):
            image = f32(seeded_tensor(f"precision.input.{k}", (1, 3, 180, 320), 1.0))
            r64 = m64.regions(image.double())
            words, previous = [], [1]
            for _ in range(steps):
                logits, _ = m64.decoder(r64, torch.tensor([[w] for w in previous]))
                words.append(int(torch.argmax(logits[-1, 0])))
                previous = [1] + words
            fed = torch.tensor([[w] for w in [1] + words[:-1]])
            l64, a64 = m64.decoder(r64, fed)
            d32, e32 = model.decoder(r64.float(), fed)
            runs.append({"input": k, "words": words,
                         "attention": [rel(e32[t], a64[t]) for t in range(steps)],
                         "logits": [rel(d32[t], l64[t]) for t in range(steps)]})
    return runs


def precision_fixture(file="precision_ill_conditioned.json", steps=12):
    """PyTorch's own f32-against-f64 differences on an ill-conditioned model (tests/it/precision.rs):
    seeded weights with every batchnorm's running variance x 0.25, so the features grow to ~10^3
    and the attention is sharp; 180x320 input from the seeded generator. The f64 model decodes
    greedily (lowest id on a tie); both precisions are then fed those words, and each step's
    ||x32 - x64||_inf / ||x64||_inf is kept for the attention and the logits: the whole model
    in f32, and the decoder alone in f32 reading the f64 features rounded to f32."""
    cfg = {
        "encoder": {"arch": "resnet50", "layers": [1, 1, 1, 1], "width": 8},
        "hidden": 32, "embed": 16, "gate": True, "tokens": SIX_TOKENS, "image_h": 180, "image_w": 320,
    }
    model = RiaModel(cfg)
    sd = seeded_state_dict(model)
    for k in sd:
        if k.endswith("running_var"):
            sd[k] = sd[k] * 0.25
    model.load_state_dict(sd, strict=True)
    model.eval()
    m64 = copy.deepcopy(model).double()
    image = f32(seeded_tensor("precision.input.9", (1, 3, 180, 320), 1.0))
    with torch.no_grad():
        r64, r32 = m64.regions(image.double()), model.regions(image)
        words, previous = [], [1]  # <SOS>
        for _ in range(steps):
            logits, _ = m64.decoder(r64, torch.tensor([[w] for w in previous]))
            words.append(int(torch.argmax(logits[-1, 0])))  # argmax: the first maximum
            previous = [1] + words
        inputs = torch.tensor([[w] for w in [1] + words[:-1]])
        l64, a64 = m64.decoder(r64, inputs)
        l32, a32 = model.decoder(r32, inputs)
        # The decoder alone: the f32 decoder reads the f64 features rounded to f32.
        d32, e32 = model.decoder(r64.float(), inputs)
    rel = lambda a, b: float((a.double() - b).abs().max() / b.abs().max())
    fixture = {
        "description": precision_fixture.__doc__,
        "config": cfg,
        "variance_scale": 0.25,
        "input": "seeded_tensor('precision.input.9', [1, 3, 180, 320], 1.0)",
        "torch": torch.__version__,
        "features_max": float(r64.abs().max()),
        "features_relative": rel(r32, r64),
        "words": words,
        "attention_relative": [rel(a32[t], a64[t]) for t in range(steps)],
        "logits_relative": [rel(l32[t], l64[t]) for t in range(steps)],
        "decoder_attention_relative": [rel(e32[t], a64[t]) for t in range(steps)],
        "decoder_logits_relative": [rel(d32[t], l64[t]) for t in range(steps)],
        "decoder_runs": decoder_runs(model, m64, steps),
    }
    path = os.path.join(OUT, file)
    with open(path, "w") as f:
        json.dump(fixture, f, indent=1)
    print(f"{path}: features up to {fixture['features_max']:.3g}")


def main():
    os.makedirs(OUT, exist_ok=True)
    if sys.argv[1:] == ["dilated"]:  # only the output-stride-16 encoders
        dilated_fixtures()
        return
    if sys.argv[1:] == ["precision"]:  # only the f32-against-f64 fixture
        precision_fixture()
        return
    precision_fixture()
    dilated_fixtures()
    torchvision_backbone_fixture("mobilenet_v2_tiny_torchvision.safetensors")
    resnet = torchvision.models.resnet50(weights=None)
    stages = [(n, getattr(resnet, n)) for n in ["conv1", "maxpool", "layer1", "layer2", "layer3", "layer4"]]
    forward_fixture("resnet50_forward.safetensors", resnet, stages, {"arch": "resnet50", "layers": [3, 4, 6, 3], "width": 64})

    mobilenet = torchvision.models.mobilenet_v2(weights=None)
    stages = [(f"features.{i}", m) for i, m in enumerate(mobilenet.features)]
    forward_fixture("mobilenet_v2_forward.safetensors", mobilenet, stages, {"arch": "mobilenet_v2", "width": 1.0, "max_repeats": None})

    resnet_cfg = {
        "encoder": {"arch": "resnet50", "layers": [1, 1, 1, 1], "width": 4},
        "hidden": 16, "embed": 8, "gate": True, "tokens": TOKENS, "image_h": 64, "image_w": 96,
    }
    decoder_fixture("decoder_resnet_gate_train.safetensors", resnet_cfg, True, ["encoder.layer4."], ["decoder.", "encoder.layer4."])

    mobilenet_cfg = {
        "encoder": {"arch": "mobilenet_v2", "width": 0.25, "max_repeats": 1},
        "hidden": 8, "embed": 8, "gate": False, "tokens": TOKENS, "image_h": 64, "image_w": 96,
    }
    decoder_fixture("decoder_mobilenet_eval.safetensors", mobilenet_cfg, False, ["encoder.features.7.", "encoder.features.8."], ["decoder.", "encoder.features.7."])


if __name__ == "__main__":
    main()
