"""Joins the rounds of tools/bench.sh into one table: per case the median of ria's and
PyTorch's round medians, the median of the per-round ratios ria/PyTorch, and their range.
    python3 tools/bench_table.py DIR   (DIR holds ria.N.tsv and torch.N.tsv)"""
import glob
import os
import statistics
import sys


def read(path):
    rows = {}
    for line in open(path):
        case, ms = line.rstrip("\n").split("\t")
        rows[case] = float(ms)
    return rows


def main(d):
    rounds = sorted(int(os.path.basename(p).split(".")[1]) for p in glob.glob(os.path.join(d, "ria.*.tsv")))
    ria = [read(os.path.join(d, f"ria.{r}.tsv")) for r in rounds]
    torch = [read(os.path.join(d, f"torch.{r}.tsv")) for r in rounds]
    cases = sorted(set.intersection(*(set(r) for r in ria + torch)))
    print(f"{'case':<56} {'ria ms':>10} {'PyTorch ms':>11} {'ratio':>6}  {'range':>11}")
    for c in cases:
        ratios = [a[c] / b[c] for a, b in zip(ria, torch)]
        r = statistics.median(ratios)
        print(f"{c:<56} {statistics.median(a[c] for a in ria):>10.2f} {statistics.median(b[c] for b in torch):>11.2f} "
              f"{r:>6.2f}  {min(ratios):>5.2f}-{max(ratios):<5.2f}")


if __name__ == "__main__":
    main(sys.argv[1])
