"""Exports torchvision's pretrained ResNet50 or MobileNetV2 weights for ria.

ria cannot download weights; a user who has torchvision's checkpoint file (or a torch
hub cache) turns it into a safetensors file ria loads as its encoder:

    /tmp/peer/bin/python tools/export_torchvision.py --arch resnet50 \
        --pth ~/.cache/torch/hub/checkpoints/resnet50-0676ba61.pth --out resnet50.safetensors
    ria train --arch resnet50 --weights resnet50.safetensors ...

The file keeps torchvision's own names (conv1.weight, layer1.0.bn1.running_mean, ...;
features.0.0.weight, ... for MobileNetV2) without the classifier head, and
num_batches_tracked as int64: ria recognizes such a backbone and loads it under
`encoder.`. Without --pth, torchvision's weights are taken from its cache
(weights="IMAGENET1K_V1"), which only works where they were downloaded before.
"""
import argparse

import torch
import torchvision
from safetensors.torch import save_file

HEADS = ("fc.", "classifier.")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", choices=["resnet50", "mobilenet_v2"], required=True)
    p.add_argument("--pth", help="a torchvision state_dict saved with torch.save")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    build = getattr(torchvision.models, args.arch)
    if args.pth:
        model = build(weights=None)
        model.load_state_dict(torch.load(args.pth, map_location="cpu", weights_only=True))
    else:
        model = build(weights="IMAGENET1K_V1")
    state = {k: v.contiguous() for k, v in model.state_dict().items() if not k.startswith(HEADS)}
    save_file(state, args.out, metadata={"format": "pt", "source": f"torchvision {torchvision.__version__} {args.arch}"})
    print(f"{args.out}: {len(state)} tensors, {sum(v.numel() for v in state.values() if v.is_floating_point()):,} numbers")


if __name__ == "__main__":
    main()
