"""The cases of benches/engine.rs in PyTorch, timed the same way (one warm-up, the median
of several runs), same shapes, same model (tools/reference_model.py), same thread count.
Prints `case<TAB>ms` lines. Run by tools/bench.sh."""
import os
import sys
import time

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(__file__))
from reference_model import RiaModel, loss  # noqa: E402

THREADS = int(os.environ.get("RIA_THREADS", "2"))
torch.set_num_threads(THREADS)
TOKENS = ["<NULL>", "<SOS>", "<EOS>", "<;>", "obstacles", "on", "the", "left", "lane", "no", "solid", "line", "right"]
FILTER = sys.argv[1] if len(sys.argv) > 1 else None


def report(name, reps, f):
    if FILTER and FILTER not in name:
        return
    f()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    times.sort()
    print(f"{name}\t{times[len(times) // 2]:.3f}", flush=True)


def main():
    for m, n, k in [(1024, 1024, 1024), (256, 3136, 576), (2048, 49, 4608), (64, 12544, 147)]:
        a, b = torch.rand(m, k) * 2 - 1, torch.rand(k, n) * 2 - 1
        report(f"matmul {m}x{n}x{k}", 7, lambda: torch.mm(a, b))
    for name, cin, cout, k, groups in [("conv 3x3 64->64 56x56 b10", 64, 64, 3, 1), ("conv 1x1 256->64 56x56 b10", 256, 64, 1, 1), ("conv depthwise 3x3 144 56x56 b10", 144, 144, 3, 144)]:
        x = torch.rand(10, cin, 56, 56, requires_grad=True)
        w = torch.rand(cout, cin // groups, k, k, requires_grad=True)
        with torch.no_grad():
            report(f"{name} forward", 5, lambda: F.conv2d(x, w, padding=k // 2, groups=groups))
        y = F.conv2d(x, w, padding=k // 2, groups=groups)
        dy = torch.rand_like(y)
        report(f"{name} backward", 5, lambda: torch.autograd.grad(y, (x, w), dy, retain_graph=True))
    bn = torch.nn.BatchNorm2d(64).train()
    x = torch.rand(10, 64, 56, 56, requires_grad=True)
    with torch.no_grad():
        report("batchnorm 64 56x56 b10 forward", 5, lambda: bn(x))
    y = bn(x)
    dy = torch.rand_like(y)
    report("batchnorm 64 56x56 b10 backward", 5, lambda: torch.autograd.grad(y, (x, bn.weight, bn.bias), dy, retain_graph=True))

    for arch in ["mobilenet_v2", "resnet50"]:
        # Build a model only when one of its cases is wanted (the peak-memory runs
        # measure one case in a process of its own), as benches/engine.rs does.
        cases = [f"{arch} {c}" for c in ["explain 1 frame 180x320 end to end", "forward b1 224x224", "forward b1 180x320", "forward b10 180x320", "train step b10 180x320 T34",
                                         "forward b1 360x640", "forward b1 720x1280", "train step b1 180x320 T34", "train step b32 180x320 T34"]]
        if arch == "mobilenet_v2":
            cases += [f"{arch} {c}" for c in ["frozen-encoder step b10 180x320 T34", "greedy decoding 1 image 180x320 34 words", "beam-5 decoding 1 image 180x320 34 words"]]
            cases.append("decoder-only step b10 60 regions f1280 T34")
            cases += [f"{n} decoding 60 cached regions f1280 34 words" for n in ("greedy", "beam-5")]
        if FILTER and not any(FILTER in c for c in cases):
            continue
        enc = {"arch": "resnet50", "layers": [3, 4, 6, 3], "width": 64} if arch == "resnet50" else {"arch": "mobilenet_v2", "width": 1.0, "max_repeats": None}
        model = RiaModel({"encoder": enc, "hidden": 128, "embed": 128, "gate": True, "tokens": TOKENS, "image_h": 180, "image_w": 320})
        model.eval()
        explain_case(arch, model)
        for b, h, w in [(1, 224, 224), (1, 180, 320), (10, 180, 320), (1, 360, 640), (1, 720, 1280)]:
            img = torch.rand(b, 3, h, w) * 4 - 2
            with torch.no_grad():
                report(f"{arch} forward b{b} {h}x{w}", 7 if b == 1 else 3, lambda: model.encoder(img))
        steps = 34

        def train_step():
            model.train()
            model.zero_grad(set_to_none=False)
            logits, _ = model(img, inputs)
            loss(logits, targets, 0).backward()

        for b in (10, 1, 32):
            inputs = torch.randint(0, len(TOKENS), (steps, b))
            targets = torch.randint(1, len(TOKENS), (steps, b))
            img = torch.rand(b, 3, 180, 320) * 4 - 2
            report(f"{arch} train step b{b} 180x320 T{steps}", 3, train_step)
        inputs = torch.randint(0, len(TOKENS), (steps, 10))
        targets = torch.randint(1, len(TOKENS), (steps, 10))
        img = torch.rand(10, 3, 180, 320) * 4 - 2
        if arch == "mobilenet_v2":
            def frozen_step():
                model.zero_grad(set_to_none=False)
                model.encoder.eval()
                with torch.no_grad():
                    regions = model.regions(img)
                logits, _ = model.decoder(regions, inputs)
                loss(logits, targets, 0).backward()

            report(f"{arch} frozen-encoder step b10 180x320 T{steps}", 3, frozen_step)
            feats = torch.rand(10, 60, 1280) * 2 - 1

            def decoder_step():
                model.zero_grad(set_to_none=False)
                logits, _ = model.decoder(feats, inputs)
                loss(logits, targets, 0).backward()

            report(f"decoder-only step b10 60 regions f1280 T{steps}", 7, decoder_step)
            model.eval()
            one = torch.rand(1, 3, 180, 320) * 4 - 2
            with torch.no_grad():
                cached = model.regions(one)
            for (name, width), from_image in [(nw, f) for f in (True, False) for nw in [("greedy", 1), ("beam-5", 5)]]:
                def decode():
                    with torch.no_grad():
                        d = model.decoder
                        x = model.regions(one) if from_image else cached
                        mean = x.mean(1)
                        h, c = d.init_h(mean), d.init_c(mean)
                        p = d.proj(x)
                        scores = torch.zeros(1)
                        words = torch.full((1,), 1, dtype=torch.long)
                        for _ in range(steps):
                            att = F.softmax(torch.bmm(p.expand(h.shape[0], -1, -1), h.unsqueeze(2)).squeeze(2) / (d.hidden ** 0.5), 1)
                            ctx = torch.bmm(att.unsqueeze(1), p.expand(h.shape[0], -1, -1)).squeeze(1)
                            ctx = torch.sigmoid(d.gate(h)) * ctx
                            h, c = d.lstm(torch.cat([ctx, d.embed(words)], 1), (h, c))
                            logp = F.log_softmax(d.out(h), 1)
                            cand = (scores.unsqueeze(1) + logp).reshape(-1)
                            top = cand.topk(width)
                            parent = top.indices // logp.shape[1]
                            words = top.indices % logp.shape[1]
                            scores = top.values
                            h, c = h[parent], c[parent]

                if from_image:
                    report(f"{arch} {name} decoding 1 image 180x320 {steps} words", 5, decode)
                else:
                    report(f"{name} decoding 60 cached regions f1280 {steps} words", 5, decode)


def greedy(model, x, max_words):
    """Greedy decoding until <EOS> (as ria's describe): the words and each one's attention."""
    d = model.decoder
    feats = model.regions(x)
    mean = feats.mean(1)
    h, c = d.init_h(mean), d.init_c(mean)
    p = d.proj(feats)
    word, words, maps = torch.ones(1, dtype=torch.long), [], []
    for _ in range(max_words):
        att = F.softmax(torch.bmm(p, h.unsqueeze(2)).squeeze(2) / (d.hidden ** 0.5), 1)
        ctx = torch.sigmoid(d.gate(h)) * torch.bmm(att.unsqueeze(1), p).squeeze(1)
        h, c = d.lstm(torch.cat([ctx, d.embed(word)], 1), (h, c))
        word = F.log_softmax(d.out(h), 1).argmax(1)
        words.append(int(word))
        maps.append(att[0])
        if words[-1] == 2:
            break
    return words, maps


def reason_spans(words):
    """(reason, the span of its words) for each phrase of PHRASES the words spell."""
    spans, start = [], 0
    for k, w in enumerate(words + [3]):
        if w in (2, 3) or k == len(words):
            phrase = [TOKENS[t] for t in words[start:k]]
            if phrase in PHRASES:
                spans.append((PHRASES.index(phrase), slice(start, k)))
            start = k + 1
            if w == 2:
                break
    return spans


def explain_case(arch, model):
    """`ria explain` on one frame end to end, as benches/engine.rs's explain_case times it:
    the JPEG read and decoded (PIL), greedy decoding, the stability check's four
    perturbations (brightness x0.8, contrast x0.8, a Gaussian blur of sigma 1, noise of
    +-0.04, each explained and its reasons' maps ranked against the frame's), and both
    figures (one tile per word, one per reason: the map upsampled bilinearly, coloured,
    blended, labelled) written as PNG. The weights are the seeded ones ria's side uses."""
    import tempfile
    import numpy as np
    import torchvision.transforms.functional as TF
    from PIL import Image, ImageDraw
    from seeded import seeded_state_dict
    name = f"{arch} explain 1 frame 180x320 end to end"
    path = os.environ.get("RIA_BENCH_EXPLAIN_FRAME")
    if not path or (FILTER and FILTER not in name):
        return
    model.load_state_dict(seeded_state_dict(model), strict=True)
    out = tempfile.mkdtemp()
    mean = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
    stops = np.array([[0.0, 0.0, 0.5], [0.0, 0.4, 1.0], [0.0, 0.9, 0.4], [1.0, 0.9, 0.0], [1.0, 0.1, 0.0]], dtype=np.float32)
    max_words = SENTENCE_LEN + 4

    def overlay(frame, att, size):
        a = F.interpolate(att.view(1, 1, 6, 10), size=frame.shape[:2], mode="bilinear", align_corners=False)[0, 0].numpy()
        a = a / max(a.max(), 1e-38)
        x = np.clip(a, 0, 1) * 4
        i = np.minimum(x.astype(int), 3)
        t = (x - i)[..., None]
        heat = stops[i] * (1 - t) + stops[i + 1] * t
        mix = (0.55 * np.sqrt(a))[..., None]
        blended = np.clip(frame / 255 * (1 - mix) + heat * mix, 0, 1)
        return Image.fromarray((blended * 255).round().astype(np.uint8)).resize(size, Image.BILINEAR)

    def rank(v):
        return v.argsort().argsort().double()

    def explain():
        rgb = np.asarray(Image.open(path).convert("RGB"))
        x = ((torch.from_numpy(rgb.astype(np.float32)).permute(2, 0, 1) / 255 - mean) / std)[None]
        with torch.no_grad():
            words, maps = greedy(model, x, max_words)
            own = {r: torch.stack(maps[s]).mean(0) for r, s in reason_spans(words)}
            pixels = x * std + mean
            blur = TF.gaussian_blur(pixels, 7, 1.0)
            noise = pixels + 0.04 * (2 * torch.rand_like(pixels) - 1)
            for p in [pixels * 0.8, 0.5 + 0.8 * (pixels - 0.5), blur, noise]:
                w2, m2 = greedy(model, (p.clamp(0, 1) - mean) / std, max_words)
                for r, s in reason_spans(w2):
                    if r in own:
                        a, b = rank(own[r]), rank(torch.stack(m2[s]).mean(0))
                        torch.corrcoef(torch.stack([a, b]))
        fw, fh = rgb.shape[1], rgb.shape[0]
        tw, th = fw // 2, fw // 2 * fh // fw
        cols = min(4, len(words))
        canvas = Image.new("RGB", (max(cols * (tw + 6) + 6, fw + 12), 30 + fh + 10 + -(-len(words) // cols) * (th + 20)), "white")
        draw = ImageDraw.Draw(canvas)
        draw.text((6, 6), " ".join(TOKENS[w] for w in words), fill=(25, 25, 25))
        canvas.paste(Image.fromarray(rgb), (6, 30))
        for k, (w, m) in enumerate(zip(words, maps)):
            xy = (6 + k % cols * (tw + 6), 30 + fh + 10 + k // cols * (th + 20))
            canvas.paste(overlay(rgb, m, (tw, th)), xy)
            draw.text((xy[0], xy[1] + th + 3), TOKENS[w], fill=(25, 25, 25))
        canvas.save(os.path.join(out, "words.png"))
        tiles = Image.new("RGB", (3 * (fw + 6) + 6, 2 * (fh + 40) + 6), "white")
        draw = ImageDraw.Draw(tiles)
        for k, (r, m) in enumerate(own.items()):
            xy = (6 + k % 3 * (fw + 6), 6 + k // 3 * (fh + 40))
            tiles.paste(overlay(rgb, m, (fw, fh)), xy)
            draw.text((xy[0], xy[1] + fh + 4), " ".join(PHRASES[r]), fill=(25, 25, 25))
        tiles.save(os.path.join(out, "reasons.png"))

    report(name, 5, explain)


PHRASES = [["obstacles", "on", "the", "left", "lane"], ["no", "lane", "on", "the", "left"], ["solid", "line", "on", "the", "left"],
           ["obstacles", "on", "the", "right", "lane"], ["no", "lane", "on", "the", "right"], ["solid", "line", "on", "the", "right"]]
SENTENCE_LEN = sum(map(len, PHRASES)) + len(PHRASES) - 1 + 2  # as Vocabulary::sentence_len


def encode(reasons):
    """As Vocabulary::encode: `<SOS> r1 <;> r2 ... <EOS> <NULL>...`, with the reason each
    token belongs to (-1 for the others)."""
    ids, owner = [1], [-1]
    for r, on in enumerate(reasons):
        if on:
            if len(ids) > 1:
                ids.append(3)
                owner.append(-1)
            ids += [TOKENS.index(w) for w in PHRASES[r]]
            owner += [r] * len(PHRASES[r])
    ids.append(2)
    owner.append(-1)
    return ids + [0] * (SENTENCE_LEN - len(ids)), owner + [-1] * (SENTENCE_LEN - len(owner))


def demo_epoch():
    """One training epoch of `ria demo`'s model on its data (benches/engine.rs's
    demo_epoch): per batch the frames and masks read and decoded (PIL, in this process,
    as ria reads them in its step), the masks pooled to the feature grid, the loss of
    src/train/mod.rs's batch_loss (eq. 4 + 0.1 x the doubly stochastic penalty + 1.0 x the
    attention supervision), backward, clipping at 5, Adam with L2 decay 5e-4."""
    import json
    import numpy as np
    from PIL import Image
    name = "demo train epoch b16 128x224 T36"
    data = os.environ.get("RIA_BENCH_DEMO_DATA")
    if not data or (FILTER and FILTER not in name):
        return
    frames = json.load(open(os.path.join(data, "train_25k_images_reasons.json")))
    torch.manual_seed(2022)
    model = RiaModel({"encoder": {"arch": "mobilenet_v2", "width": 0.35, "max_repeats": 2}, "hidden": 64, "embed": 32, "gate": True,
                      "tokens": TOKENS, "image_h": 128, "image_w": 224}).train()
    opt = torch.optim.Adam(model.parameters(), lr=2e-3, weight_decay=5e-4)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)

    def step(batch):
        images, labels, owners, masks = [], [], [], []
        for f in batch:
            img = np.asarray(Image.open(os.path.join(data, "lastframe", "data", f["file_name"])).convert("RGB"), dtype=np.float32)
            images.append((torch.from_numpy(img).permute(2, 0, 1) / 255 - mean) / std)
            ids, owner = encode([bool(v) for v in f["reason"][15:21]])
            labels.append(ids)
            owners.append(owner)
            bits = np.asarray(Image.open(os.path.join(data, "masks", f["file_name"][:-4] + ".png")), dtype=np.uint8)
            masks.append(torch.from_numpy(np.stack([(bits >> r) & 1 for r in range(6)]).astype(np.float32)))
        x = torch.stack(images)
        seq = torch.tensor(labels).t()  # [L, B]
        inputs, targets = seq[:-1], seq[1:]
        cells = F.adaptive_avg_pool2d(torch.stack(masks), (4, 7)).flatten(2)  # [B, 6, S]: the cells' shares
        cells = cells / cells.sum(2, keepdim=True).clamp_min(1e-12)
        owner = torch.tensor(owners).t()[1:]  # [T, B]: the reason of each target word
        beta = torch.zeros(owner.shape[0], len(batch), cells.shape[2])
        for t, b in (owner >= 0).nonzero().tolist():
            beta[t, b] = cells[b, owner[t, b]]
        opt.zero_grad(set_to_none=False)
        logits, alphas = model(x, inputs)
        b = len(batch)
        total = loss(logits, targets, 0)
        total = total + 0.1 / b * ((1 - alphas.sum(0)) ** 2).sum()
        total = total - 1.0 / b * (beta * alphas.clamp_min(1e-12).log()).sum()
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()

    order = [frames[i] for i in torch.randperm(len(frames)).tolist()]
    step(order[:16])
    t = time.perf_counter()
    for i in range(0, len(order), 16):
        step(order[i:i + 16])
    print(f"{name}\t{(time.perf_counter() - t) * 1e3:.3f}", flush=True)


if __name__ == "__main__":
    main()
    demo_epoch()
