"""Joins the rounds of tools/bench.sh into one table: per case the median of ria's and
PyTorch's round medians, the median of the per-round ratios ria/PyTorch, and their range;
for a GEMM-bound case (a product or a dense convolution) ria's GFLOP/s and, when DIR
holds the machine's peak readings (`peak`, one GFLOP/s a line), its share of the higher.
    [FORMAT=markdown] python3 tools/bench_table.py DIR   (DIR holds ria.N.tsv and torch.N.tsv)"""
import glob
import math
import os
import re
import statistics
import sys


def read(path):
    rows = {}
    for line in open(path):
        case, ms = line.rstrip("\n").split("\t")
        rows[case] = float(ms)
    return rows


def flops(case):
    """A GEMM-bound case's floating-point operations: 2·m·n·k for a product; a
    convolution's direct form, 2·N·K·C·kh·kw·H·W (stride 1, same padding), twice that for
    the backward's two gradients. None for any other case."""
    m = re.fullmatch(r"matmul (\d+)x(\d+)x(\d+)", case)
    if m:
        a, b, c = map(int, m.groups())
        return 2 * a * b * c
    m = re.fullmatch(r"conv (\d)x\d (\d+)->(\d+) (\d+)x(\d+) b(\d+) (forward|backward)", case)
    if m:
        kk, c, k, h, w, n = map(int, m.groups()[:6])
        direct = 2 * n * k * c * kk * kk * h * w
        return direct * (2 if m.group(7) == "backward" else 1)
    return None


def ms(v):
    """At least three significant figures, without an exponent (15144, 6.52, 0.831)."""
    return f"{v:.{max(0, 2 - math.floor(math.log10(abs(v))))}f}" if v else "0"


def main(d):
    rounds = sorted(int(os.path.basename(p).split(".")[1]) for p in glob.glob(os.path.join(d, "ria.*.tsv")))
    ria = [read(os.path.join(d, f"ria.{r}.tsv")) for r in rounds]
    torch = [read(os.path.join(d, f"torch.{r}.tsv")) for r in rounds]
    cases = sorted(set.intersection(*(set(r) for r in ria + torch)))
    path = os.path.join(d, "peak")
    readings = [float(x) for x in open(path).read().split()] if os.path.exists(path) else []
    peak = max(readings, default=None)
    markdown = os.environ.get("FORMAT") == "markdown"
    if markdown:
        print("| case | ria ms | PyTorch ms | ratio (range) | GFLOP/s, share of peak |")
        print("| --- | --- | --- | --- | --- |")
    else:
        print(f"{'case':<56} {'ria ms':>10} {'PyTorch ms':>11} {'ratio':>6}  {'range':>11}  GFLOP/s, share of peak")
    for c in cases:
        ratios = [a[c] / b[c] for a, b in zip(ria, torch)]
        r = statistics.median(ratios)
        ria_ms = statistics.median(a[c] for a in ria)
        torch_ms = statistics.median(b[c] for b in torch)
        f = flops(c)
        rate = "" if f is None else f"{f / ria_ms / 1e6:.0f}"
        if rate and peak:
            rate += f", {100 * f / ria_ms / 1e6 / peak:.0f} %"
        if markdown:
            print(f"| {c} | {ms(ria_ms)} | {ms(torch_ms)} | {r:.2f} ({min(ratios):.2f}–{max(ratios):.2f}) | {rate} |")
        else:
            print(f"{c:<56} {ria_ms:>10.2f} {torch_ms:>11.2f} {r:>6.2f}  {min(ratios):>5.2f}-{max(ratios):<5.2f}  {rate}")


if __name__ == "__main__":
    main(sys.argv[1])
