"""The ria model in PyTorch, with exactly ria's parameter names and layouts.

ria is never built or run with Python; this file exists so anyone can check ria's numbers
against PyTorch (tools/make_fixtures.py writes the committed test fixtures with it).

  RiaModel.encoder: torchvision's ResNet50 (v1.5) or MobileNetV2 backbone without its
                    classifier, names as torchvision's state_dict ("encoder.layer1.0.conv1.weight",
                    "encoder.features.1.conv.0.0.weight")
  RiaModel.decoder: proj (no bias), init_h, init_c, embed, lstm (LSTMCell), gate (optional), out
"""
import math

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision
from torchvision.models.resnet import Bottleneck


class ResNetEncoder(nn.Module):
    """torchvision's ResNet (Bottleneck blocks) up to layer4; layers=(3,4,6,3), width=64 is
    resnet50 without avgpool/fc, module for module (torchvision's own Bottleneck class)."""

    def __init__(self, layers=(3, 4, 6, 3), width=64):
        super().__init__()
        self.conv1 = nn.Conv2d(3, width, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        inplanes = width
        for i, n in enumerate(layers):
            planes = width << i
            blocks = []
            for b in range(n):
                stride = (1 if i == 0 else 2) if b == 0 else 1
                downsample = None
                if stride != 1 or inplanes != planes * Bottleneck.expansion:
                    downsample = nn.Sequential(
                        nn.Conv2d(inplanes, planes * Bottleneck.expansion, kernel_size=1, stride=stride, bias=False),
                        nn.BatchNorm2d(planes * Bottleneck.expansion),
                    )
                blocks.append(Bottleneck(inplanes, planes, stride, downsample))
                inplanes = planes * Bottleneck.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
        self.feature_dim = inplanes

    def forward(self, x):
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


class MobileNetV2Encoder(nn.Module):
    """torchvision's MobileNetV2 `features` (no classifier); max_repeats caps n per stage."""

    SETTING = [[1, 16, 1, 1], [6, 24, 2, 2], [6, 32, 3, 2], [6, 64, 4, 2], [6, 96, 3, 1], [6, 160, 3, 2], [6, 320, 1, 1]]

    def __init__(self, width=1.0, max_repeats=None):
        super().__init__()
        setting = [[t, c, n if max_repeats is None else min(n, max_repeats), s] for t, c, n, s in self.SETTING]
        net = torchvision.models.mobilenet_v2(weights=None, width_mult=width, inverted_residual_setting=setting)
        self.features = net.features
        self.feature_dim = net.last_channel

    def forward(self, x):
        return self.features(x)


def make_encoder(cfg):
    """The encoder a ria ModelConfig's "encoder" entry describes."""
    if cfg["arch"] == "resnet50":
        return ResNetEncoder(tuple(cfg["layers"]), cfg["width"])
    if cfg["arch"] == "mobilenet_v2":
        return MobileNetV2Encoder(cfg["width"], cfg.get("max_repeats"))
    raise ValueError(f"unknown arch {cfg['arch']}")


class Decoder(nn.Module):
    """The paper's eqs. 1-5, step for step as src/models/decoder.rs."""

    def __init__(self, feature_dim, hidden, embed, vocab, gate):
        super().__init__()
        self.hidden = hidden
        self.proj = nn.Linear(feature_dim, hidden, bias=False)
        self.init_h = nn.Linear(feature_dim, hidden)
        self.init_c = nn.Linear(feature_dim, hidden)
        self.embed = nn.Embedding(vocab, embed)
        self.lstm = nn.LSTMCell(hidden + embed, hidden)
        self.gate = nn.Linear(hidden, hidden) if gate else None
        self.out = nn.Linear(hidden, vocab)

    def forward(self, features, inputs):
        """features X: [B, S, f]; inputs: [T, B] word ids fed at each step (teacher forcing).
        Returns logits [T, B, V] and attention [T, B, S]."""
        mean = features.mean(dim=1)
        h, c = self.init_h(mean), self.init_c(mean)
        x = self.proj(features)  # [B, S, d]
        logits, alphas = [], []
        for t in range(inputs.shape[0]):
            score = torch.bmm(x, h.unsqueeze(2)).squeeze(2) / math.sqrt(self.hidden)
            alpha = F.softmax(score, dim=1)
            ctx = torch.bmm(alpha.unsqueeze(1), x).squeeze(1)
            if self.gate is not None:
                ctx = torch.sigmoid(self.gate(h)) * ctx
            h, c = self.lstm(torch.cat([ctx, self.embed(inputs[t])], dim=1), (h, c))
            logits.append(self.out(h))
            alphas.append(alpha)
        return torch.stack(logits), torch.stack(alphas)


class RiaModel(nn.Module):
    def __init__(self, cfg):
        """cfg: a ria ModelConfig as a dict (the JSON ria stores under "ria.model")."""
        super().__init__()
        self.encoder = make_encoder(cfg["encoder"])
        self.decoder = Decoder(self.encoder.feature_dim, cfg["hidden"], cfg["embed"], len(cfg["tokens"]), cfg["gate"])

    def regions(self, images):
        """images [B, 3, H, W] -> region features X [B, S = h*w, f]."""
        return self.encoder(images).flatten(2).transpose(1, 2)

    def forward(self, images, inputs):
        return self.decoder(self.regions(images), inputs)


def loss(logits, targets, ignore_index):
    """Eq. 4 averaged over the batch: sum over steps of cross-entropy, / B; targets equal to
    ignore_index (the padding) are left out."""
    steps, batch, vocab = logits.shape
    total = F.cross_entropy(logits.reshape(steps * batch, vocab), targets.reshape(-1), ignore_index=ignore_index, reduction="sum")
    return total / batch
